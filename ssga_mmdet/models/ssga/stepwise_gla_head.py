"""The multi-stage stepwise network (paper Sec. 3.2-3.4): stage i refines the current frame's
objects with the i-th past frame, and at test time stops once two consecutive stages agree.

What "agree" compares (``test_cfg.stop_on``). The paper takes the cosine similarity of the
embeddings dE_i and dE_{i-1} (``'embeds'``). On the ToyVID study's Faster R-CNN model that
cosine (score-weighted over a frame's objects) is high on every frame at every stage, since a
stage adds a residual to a non-negative FC feature, so delta = 0.9 stops after the first stage
on almost every frame and gives back the gain on degraded frames. ``'predictions'`` compares
what a frame would report, class distributions times box IoU, each object weighted by its
score; it discounts exactly the low-score objects of degraded frames whose scores the stages
raise, so it stops there early too. The default, ``'scores'``, watches what the ranking of
detections reads, the class probabilities, unweighted: a frame stops once no probability of
any of its objects moves by more than 1 - delta (the study report has the numbers for all
three rules).
"""
from typing import List, Optional, Sequence

import torch
import torch.nn.functional as F
from mmdet.registry import MODELS
from mmdet.structures.bbox import bbox_overlaps
from mmengine.model import BaseModule
from torch import Tensor, nn

from ..video.frame_objects import FrameObjects, NeighbourFrame, batched_rois, take_rows
from .global_local_stage import LOCAL, NEIGHBOUR_EMBEDS, GlobalLocalStage, profiled
from ..video.roi_sampler import GatherRoIAlign, one_pixel_table, shared_table

ROI_SOURCES = ('glimpse', 'matched')
ROI_ALIGNS = ('gather', 'mmcv')
# Labels of the head's parts in torch.profiler traces (tools/analysis_tools/benchmark.py
# --breakdown); the stage's own parts are labelled in global_local_stage.py.
HEAD, STAGE, ROI_EXTRACTION, NEIGHBOUR_MATCH, BOX_CONVERSION, STOP, REMEMBER = (
    'ssga/head', 'ssga/stage', 'ssga/roi_extraction', 'ssga/neighbour_match',
    'ssga/box_conversion', 'ssga/stop_criterion', 'ssga/remember')
# The RoI extractor of the RoI-reading local features when a config names none: REGO's 7 x 7
# RoIAlign over the four finest levels of a 256-channel FPN.
DEFAULT_ROI_EXTRACTOR = dict(
    type='SingleRoIExtractor',
    roi_layer=dict(type='RoIAlign', output_size=7, sampling_ratio=2),
    out_channels=256,
    featmap_strides=[8, 16, 32, 64])
# RoI features read at once on the CPU (``StepwiseGLAHead.local_from_rois`` says why)
ROI_BLOCK_BYTES = 8 * 2**20
STOP_ON = ('predictions', 'embeds', 'scores')
TEST_SCORES = ('last', 'mean')
TEST_CFG_KEYS = ('delta', 'stop_on', 'max_stages', 'scores', 'temperature')  # one home each


@MODELS.register_module()
class StepwiseGLAHead(BaseModule):
    """Args:
        num_stages (int): l, the number of stages = past frames used in training.
        embed_dims (int): D of the object embeddings; filled in from the base detector by
            ``SSGAVideoDetector`` when omitted.
        hidden_dims (int, optional): width the stages aggregate in (default D); e.g. 256 for
            1024-d R-CNN embeddings keeps a stage about 1 GFLOP at 300 objects.
        cls_out_channels (int): filled in from the base detector's head.
        num_heads (int): heads of the cross-attention.
        roi_extractor (dict, optional): mmdet RoI extractor over the neighbour's feature
            levels (R); its ``featmap_strides`` name the levels used, its ``out_channels``
            their width C. None: ``DEFAULT_ROI_EXTRACTOR``, or no extractor at all with
            ``local_features='neighbour_embeds'``, which reads no RoI (and refuses one).
        glimpse_scales (Sequence[float]): beta_i, how much stage i enlarges the current box
            (centre kept) to look for the object in the i-th neighbour, which it may have
            moved away from; one per stage.
        alpha (float): weight of B_{i-1} in B_i = N_box(dE_i) + alpha * B_{i-1}.
        roi_source (str): 'glimpse' samples the enlarged current box; 'matched' samples the
            neighbour's own base box overlapping the current box best, falling back to the
            glimpse where that IoU is below ``match_iou_thr``. Glimpse is the paper's and
            the default; matched also computes every reference's base boxes in training, and
            suits local features embedded by the base's own box head (the toy Faster R-CNN
            config: its RoI is then one of the kind that head was trained on; see the study
            report). Either box is clipped to the image (as REGO clips its glimpses).
        match_iou_thr (float): see ``roi_source``.
        confident_matches_only (bool): a current object takes its matched neighbour box (its
            embedding or RoI) only where the base scored that box at least as high as the
            current object, and its own dE_0 (or glimpse) elsewhere, as where none matches.
            Why: the past frames are what a degraded frame gains from, but a clean frame's
            matched past view is often the degraded one (a blurred frame before a sharp
            one), which has nothing to add; the base's own confidence in each view is the
            online signal that tells them apart (no per-frame flag). False: the IoU alone.
        ffn_ratio (int), dropout (float), sigma_in_hidden (bool), local_features (str),
            linear_reg (bool): of each stage (see ``GlobalLocalStage``); with
            local_features='base_head' the RoI features are embedded by the adapter's
            ``embed_rois`` (the base's frozen box head), so ``roi_extractor`` must give what
            that head reads (its channels and output size). With 'neighbour_embeds' L_i is
            the base's embedding of the neighbour's own box B_0 that overlaps the current
            box best (``adapter.memory_entry``: a DETR query's decoder state, R-CNN's box head
            on that box, or the proposal and its dE_0 with the two-stage adapter's
            ``memory_boxes='proposals'``), computed once, when the neighbour was the
            current frame; where no box reaches ``match_iou_thr``, the current object's own
            dE_0 (as a frame with no past is its own reference). The matched RoIs of
            'base_head', embedded once per frame instead of once per stage; the memory keeps
            a frame's N boxes and embeddings instead of its feature maps. It needs
            ``roi_source='matched'`` (and ignores ``glimpse_scales``).
        memory_objects (int, optional): how many of a frame's objects ``remember`` keeps for
            the later frames' matching (boxes, and with 'neighbour_embeds' their embeddings):
            its best-scoring ones, so that a frame embeds K boxes instead of N. A cost knob,
            not a free one: the current objects whose best match was among the dropped
            (background proposals matching background) then read their own dE_0, and the
            stages lean on those matches to keep background scores down (the study note
            measures K = 30 of 100). None: all of them (the configs).
        roi_align (str): how the RoI features are computed, same numbers either way:
            'gather' (``GatherRoIAlign``: one weighted gather over the channel-last pixels
            of all levels, which ``remember`` stores once per frame) or 'mmcv' (the
            ``roi_extractor`` module itself, one mmcv RoIAlign call per level). 'gather'
            needs RoIAlign layers with avg pooling.
        test_cfg (dict): ``delta`` (stop once stage i's and stage i-1's outputs agree more
            than this, see ``agreement``: 1.0 runs every stage, -1.0 only the first one),
            ``stop_on`` (which outputs: 'scores', the class probabilities of stage i and
            i-1, unweighted; 'predictions', class distributions and boxes, score-weighted;
            or 'embeds', dE_i and dE_{i-1}; see the module docstring) and
            ``max_stages`` (None: all trained stages), ``scores`` (the logits a frame reports:
            'last', the last stage's, the paper's; 'mean', the mean of the base's and every
            stage's that ran, as Cascade R-CNN averages its stages' scores at test: the
            base's own confidence keeps a say, which gives back some of the stages' gain on
            degraded frames for some on clean ones; see the study note), ``temperature``
            (T: the reported logits are divided by it; 1.0, the paper's, leaves them; the
            stop criterion reads the stages' own logits either way; with ``max_stages=0``
            the base's logits stay as they are). The stages are finetuned on the base's
            training videos, where the frozen base is far more often right than on new
            videos, and learn to sharpen its class probabilities; on new videos that
            sharpening ranks confidently wrong classes high and drops low-scoring right ones
            below the detector's score threshold. T > 1 softens the reported probabilities
            (the study report measures it on the study datasets and on unseen ones). It
            matters for softmax classifiers (R-CNN's, the toy SMCA-DETR's), where it
            reweighs each class against the others and background; sigmoid ones (DINO,
            Deformable DETR) score each class by a monotone map of its own logit, so T
            reorders nothing there. All can change after training.
    """

    def __init__(self,
                 num_stages: int = 4,
                 embed_dims: Optional[int] = None,
                 hidden_dims: Optional[int] = None,
                 cls_out_channels: Optional[int] = None,
                 num_heads: int = 8,
                 roi_extractor: Optional[dict] = None,
                 glimpse_scales: Sequence[float] = (3.0, 2.0, 1.5, 1.0),
                 alpha: float = 1.0,
                 roi_source: str = 'glimpse',
                 match_iou_thr: float = 0.5,
                 confident_matches_only: bool = False,
                 memory_objects: Optional[int] = None,
                 ffn_ratio: int = 4,
                 dropout: float = 0.0,
                 sigma_in_hidden: bool = False,
                 local_features: str = 'roi_conv',
                 linear_reg: bool = False,
                 roi_align: str = 'gather',
                 test_cfg: dict = dict(delta=0.9, stop_on='scores', max_stages=None),
                 init_cfg=None):
        super().__init__(init_cfg=init_cfg)
        if embed_dims is None or cls_out_channels is None:
            raise ValueError('embed_dims and cls_out_channels must be set (SSGAVideoDetector '
                             'fills them in from the base detector)')
        if roi_align not in ROI_ALIGNS:
            raise ValueError(f'roi_align must be one of {ROI_ALIGNS}, got {roi_align!r}')
        if roi_source not in ROI_SOURCES:
            raise ValueError(f'roi_source must be one of {ROI_SOURCES}, got {roi_source!r}')
        if local_features != NEIGHBOUR_EMBEDS and len(glimpse_scales) != num_stages:
            raise ValueError(f'glimpse_scales needs one scale per stage: {num_stages} stages, '
                             f'{len(glimpse_scales)} scales {tuple(glimpse_scales)}')
        unknown = set(test_cfg) - set(TEST_CFG_KEYS)
        if unknown:
            raise ValueError(f'unknown test_cfg keys {sorted(unknown)}; known: '
                             f'{", ".join(TEST_CFG_KEYS)}')
        self.num_stages = num_stages
        self.local_features = local_features
        if local_features == NEIGHBOUR_EMBEDS:
            if roi_extractor is not None:
                raise ValueError('local_features=\'neighbour_embeds\' reads no RoI: set '
                                 'roi_extractor=None')
            if roi_source != 'matched':
                raise ValueError(f'local_features=\'neighbour_embeds\' takes the matched '
                                 f'neighbour object\'s embedding: needs roi_source=\'matched\', '
                                 f'got {roi_source!r}')
            self.roi_extractor, self.num_levels = None, 0
            channels, roi_size = 0, 0
        else:
            self.roi_extractor = MODELS.build(roi_extractor or DEFAULT_ROI_EXTRACTOR)
            self.num_levels = len(self.roi_extractor.featmap_strides)
            channels = self.roi_extractor.out_channels
            roi_size = self.roi_extractor.roi_layers[0].output_size
            if roi_size[0] != roi_size[1]:
                raise ValueError(f'square RoIs expected, got output_size {roi_size}')
            roi_size = roi_size[0]
        self.stages = nn.ModuleList(
            GlobalLocalStage(embed_dims, hidden_dims or embed_dims, channels, roi_size,
                             num_heads, cls_out_channels, ffn_ratio, dropout, sigma_in_hidden,
                             local_features, linear_reg)
            for _ in range(num_stages))
        self.roi_align = roi_align
        self.gather_roi_align = (GatherRoIAlign(self.roi_extractor)
                                 if roi_align == 'gather' and self.roi_extractor is not None
                                 else None)
        self.glimpse_scales = tuple(float(s) for s in glimpse_scales)
        self.alpha = alpha
        self.roi_source = roi_source
        self.match_iou_thr = match_iou_thr
        self.confident_matches_only = confident_matches_only
        if confident_matches_only and roi_source != 'matched':
            raise ValueError('confident_matches_only weighs matched neighbour boxes: needs '
                             f'roi_source=\'matched\', got {roi_source!r}')
        if memory_objects is not None and memory_objects < 1:
            raise ValueError(f'memory_objects must be >= 1 or None, got {memory_objects}')
        self.memory_objects = memory_objects
        self.delta = test_cfg.get('delta', 0.9)
        self.stop_on = test_cfg.get('stop_on', 'scores')
        if self.stop_on not in STOP_ON:
            raise ValueError(f'test_cfg.stop_on must be one of {STOP_ON}, got {self.stop_on!r}')
        self.max_stages = test_cfg.get('max_stages', None)
        self.temperature = float(test_cfg.get('temperature', 1.0))
        if not self.temperature > 0:
            raise ValueError(f'test_cfg.temperature must be > 0, got {self.temperature}')
        self.test_scores = test_cfg.get('scores', 'last')
        if self.test_scores not in TEST_SCORES:
            raise ValueError(f'test_cfg.scores must be one of {TEST_SCORES}, '
                             f'got {self.test_scores!r}')

    @property
    def test_stages(self) -> int:
        """How many stages inference may use."""
        if self.max_stages is None:
            return self.num_stages
        if not 0 <= self.max_stages <= self.num_stages:
            raise ValueError(f'max_stages={self.max_stages} outside 0..{self.num_stages} '
                             f'(the model was trained with {self.num_stages} stages)')
        return self.max_stages

    @property
    def reads_neighbour_boxes(self) -> bool:
        """Whether a neighbour frame must bring its own base objects ('matched' RoIs or
        embeddings); glimpses need only its features, so training then skips the
        references' detection heads."""
        return self.roi_source == 'matched'

    def remember(self, feats: Sequence[Tensor], frame: Optional[FrameObjects], adapter,
                 frame_id: int = -1,
                 recycled: Optional[NeighbourFrame] = None) -> NeighbourFrame:
        """What a frame (B images) leaves for the stages of the frames after it, in training
        (the references) and in the test memory alike: only what they read. The sampled
        feature levels (B, C, h, w) of ``feats``, for RoI-reading local features; and of its
        base objects ``frame`` (None when they are not read: glimpses), for 'matched' RoIs
        its boxes B_0 (B, M, 4) (``adapter.memory_entry``: a two-stage adapter may keep
        the proposals instead), for 'neighbour_embeds' also their embeddings (B, M, D),
        for ``confident_matches_only`` their scores (B, M). At test with
        ``roi_align='gather'`` the levels are stored channel-last in one buffer (same
        shapes and values, see ``one_pixel_table``), the table every later stage samples
        from, so the conversion happens once per frame instead of once per stage (training
        batches regroup their references per sample, which copies them anyway).
        ``recycled``: an entry the memory has dropped, which no frame reads any more; its
        table, if it has the size, is overwritten with this frame's instead of a new one
        being allocated (``channel_last_copy`` says why)."""
        with profiled(REMEMBER):
            feats = tuple(f.detach() for f in feats[:self.num_levels])
            if feats and self.gather_roi_align is not None and not self.training:
                spare = None if recycled is None or not recycled.feats else shared_table(
                    recycled.feats)
                feats = one_pixel_table(feats, spare)
            if not self.reads_neighbour_boxes:
                return NeighbourFrame(feats, feats[0].new_zeros(len(feats[0]), 0, 4),
                                      frame_id=frame_id)
            if frame is None:
                raise ValueError(f'roi_source=\'matched\' reads the neighbour\'s base '
                                 f'objects: remember() needs the frame\'s FrameObjects')
            keep = None  # (B, K) the best-scoring objects, or all of them
            if self.memory_objects is not None and self.memory_objects < frame.scores.shape[1]:
                keep = frame.scores.detach().topk(self.memory_objects, dim=1).indices
            boxes, embeds, scores = adapter.memory_entry(
                frame, keep, embeds=self.local_features == NEIGHBOUR_EMBEDS,
                scores=self.confident_matches_only)
            return NeighbourFrame(feats, boxes, embeds, frame_id, scores)

    def extract_rois(self, feats: Sequence[Tensor], rois: Tensor) -> Tensor:
        """R: (B*N, C, S, S) RoI features of the (B*N, 5) rois on a neighbour's levels."""
        feats = tuple(feats[:self.num_levels])
        if self.gather_roi_align is not None:
            return self.gather_roi_align(feats, rois)
        # mmcv's CPU kernel reads its input as contiguous NCHW memory whatever its strides
        return self.roi_extractor(tuple(f.contiguous() for f in feats), rois)

    def local_from_rois(self, stage: GlobalLocalStage, feats: Sequence[Tensor], rois: Tensor,
                        adapter) -> Tensor:
        """L_i (B*N, H) of the (B*N, 5) rois on a neighbour's levels: R, for 'base_head' the
        base's frozen box head on its output, then the stage's projection. On the CPU the
        rois go through in blocks of at most ``ROI_BLOCK_BYTES`` of RoI features: all 300
        RoIs of Deformable DETR's 7 x 7 x 256 at once make ~15 MB intermediates that the C
        allocator maps anew page by page at every stage, which costs more than the stage's
        arithmetic, while blocks up to 8 MB stay allocated between uses (the R-50 Faster
        R-CNN's 300 RoIs of 5 x 5 x 256 are one block: each block repeats the gather's index
        arithmetic and the projection's kernel permutation); on a GPU the caching allocator
        keeps them either way."""
        c, size = feats[0].shape[1], stage.roi_size
        block = (max(1, ROI_BLOCK_BYTES // (c * size * size * feats[0].element_size()))
                 if rois.device.type == 'cpu' else max(len(rois), 1))
        local = []
        for part in rois.split(block):
            with profiled(ROI_EXTRACTION):
                x = self.extract_rois(feats, part)
                if self.local_features == 'base_head':
                    with torch.no_grad():  # frozen, and its input needs no grad
                        x = adapter.embed_rois(x)
            with profiled(LOCAL):
                local.append(stage.project_local(x))
        return local[0] if len(local) == 1 else torch.cat(local)

    def forward(self, frame: FrameObjects, neighbours: List[NeighbourFrame], adapter,
                delta: Optional[float] = None) -> List[dict]:
        """Refine ``frame``'s objects stage by stage, neighbour i feeding stage i + 1.

        ``adapter`` converts boxes (``to_xyxy``, ``refine``), scores objects and lends the
        base classifier. With
        ``delta`` None every neighbour's stage runs (training); otherwise it stops early as
        described in the class docstring. Returns one dict per stage run, with ``logits``
        (B, N, K), ``boxes`` B_i and ``prev_boxes`` B_{i-1} (B, N, 4) in the adapter's
        parametrisation, ``deltas`` (B, N, 4) and ``embeds`` (B, N, D).

        Objects that only pad a batch (``frame.state['padding']`` True, two-stage frames)
        are no attention keys and do not count in the stop criterion.
        """
        if len(neighbours) > self.num_stages:
            raise ValueError(f'{len(neighbours)} neighbours for {self.num_stages} stages')
        if not neighbours:
            return []
        if delta is not None and delta < self.least_agreement:
            neighbours = neighbours[:1]  # every frame would stop after the first stage
        padding = frame.state.get('padding')  # (B, N), or None: nothing pads the batch
        # the stop criterion's weight of each object: 0 for those that only pad the batch
        unpadded = None if padding is None else (~padding).to(frame.scores.dtype)
        with profiled(HEAD):
            embeds, boxes, logits = frame.embeds, frame.boxes, frame.logits
            base_embeds = embeds.detach()  # dE_0: an unmatched object's own reference
            # (B, N): what a neighbour's score is compared with (confident_matches_only)
            base_scores = frame.scores.detach() if self.confident_matches_only else None
            boxes_xyxy = frame.boxes_xyxy  # B_0 in pixels, as the adapter gives it
            prev_probs = prev_scores = None  # of stage i - 1, kept for the stop criterion
            weighted = self.stop_on != 'scores'  # the stop weighs objects by their scores
            outputs = []
            for i, neighbour in enumerate(neighbours):
                if len(neighbour.feats) < self.num_levels:
                    raise ValueError(f'neighbour has {len(neighbour.feats)} feature levels, '
                                     f'the roi_extractor samples {self.num_levels}')
                with profiled(f'{STAGE}{i + 1}'):
                    stage = self.stages[i]
                    if self.local_features == NEIGHBOUR_EMBEDS:
                        with profiled(NEIGHBOUR_MATCH):
                            matched = self.matched_embeds(boxes_xyxy, neighbour, base_embeds,
                                                          base_scores)
                        with profiled(LOCAL):
                            local = stage.project_local(matched)
                    else:
                        with profiled(ROI_EXTRACTION):
                            # clipped to each image's w, h, w, h (B, 1, 4), which both
                            # adapters keep in the frame's state
                            rois = self.neighbour_rois(i, boxes_xyxy, neighbour,
                                                       frame.state.get('img_wh'), base_scores)
                        local = self.local_from_rois(stage, neighbour.feats, rois, adapter)
                    new_embeds, new_logits, deltas = stage(
                        embeds, local, adapter.base_classifier, padding)
                    with profiled(BOX_CONVERSION):
                        # as Deformable DETR's refinement: no gradient across stages
                        prev_boxes, prev_xyxy = boxes.detach(), boxes_xyxy
                        boxes = adapter.refine(prev_boxes, deltas, self.alpha, frame)
                        last = i + 1 == len(neighbours)
                        boxes_xyxy = None if last else adapter.to_xyxy(boxes, frame)
                    outputs.append(dict(logits=new_logits, boxes=boxes, deltas=deltas,
                                        embeds=new_embeds, prev_boxes=prev_boxes))
                    # an agreement is at most 1: with delta >= 1 no frame stops early
                    if delta is None or delta >= 1.0 or last:
                        embeds, logits = new_embeds, new_logits
                        continue
                    with profiled(STOP):
                        if i == 0:
                            prev_scores = adapter.scores(logits) if weighted else None
                            if self.stop_on != 'embeds':
                                prev_probs = adapter.class_probs(logits)
                        scores = adapter.scores(new_logits) if weighted else None
                        probs = (adapter.class_probs(new_logits)
                                 if self.stop_on != 'embeds' else None)
                        similarity = self.similarity(
                            (new_embeds, probs, boxes_xyxy), (embeds, prev_probs, prev_xyxy))
                        weights = torch.maximum(scores, prev_scores) if weighted else None
                        if unpadded is not None:
                            weights = unpadded if weights is None else weights * unpadded
                        stop = self.agreement(similarity, weights) > delta
                    if stop:
                        break
                    embeds, logits, prev_probs, prev_scores = new_embeds, new_logits, probs, scores
        return outputs

    def final_logits(self, frame: FrameObjects, outputs: List[dict]) -> Tensor:
        """(B, N, K) the logits a frame reports: the last stage's (``test_cfg.scores='last'``,
        the paper's), or the mean of the base's and every stage's that ran ('mean', Cascade
        R-CNN's test-time average of its stages' classification scores), divided by
        ``test_cfg.temperature``; the base's own where no stage ran (``max_stages=0``: the
        base detector's result)."""
        if not outputs:
            return frame.logits
        if self.test_scores == 'last':
            logits = outputs[-1]['logits']
        else:
            logits = torch.stack([frame.logits] + [o['logits'] for o in outputs]).mean(0)
        return logits if self.temperature == 1.0 else logits / self.temperature

    def matched(self, boxes_xyxy: Tensor, neighbour: NeighbourFrame, values: Tensor,
                fallback: Tensor, own_scores: Optional[Tensor] = None) -> Tensor:
        """(B, N, F): for each current box (B, N, 4), the row of the neighbour's ``values``
        (B, M, F: its boxes or their embeddings) of its box that overlaps it best, or the
        ``fallback`` row (B, N, F) where that IoU is below ``match_iou_thr`` or the
        neighbour has no box; with ``confident_matches_only`` also where the neighbour's
        score of that box is below the current object's (``own_scores`` (B, N))."""
        if neighbour.boxes_xyxy.shape[1] == 0:
            return fallback
        best_iou, best = pairwise_iou(boxes_xyxy.detach(), neighbour.boxes_xyxy).max(-1)
        use = best_iou >= self.match_iou_thr
        if self.confident_matches_only:
            if neighbour.scores is None or own_scores is None:
                raise ValueError('confident_matches_only compares the neighbour\'s and the '
                                 'current object\'s base scores: both are needed')
            use = use & (torch.gather(neighbour.scores, 1, best) >= own_scores)
        return torch.where(use[..., None], take_rows(values, best), fallback)

    def matched_embeds(self, boxes_xyxy: Tensor, neighbour: NeighbourFrame,
                       own_embeds: Tensor, own_scores: Optional[Tensor] = None) -> Tensor:
        """L_i for 'neighbour_embeds': (B*N, D), the neighbour's embedding (B, M, D) of the
        box matching each current box, the object's own ``own_embeds`` (B, N, D) where none
        matches (see ``matched``)."""
        return self.matched(boxes_xyxy, neighbour, neighbour.embeds, own_embeds,
                            own_scores).flatten(0, 1)

    def neighbour_rois(self, stage: int, boxes_xyxy: Tensor, neighbour: NeighbourFrame,
                       img_wh: Optional[Tensor] = None,
                       own_scores: Optional[Tensor] = None) -> Tensor:
        """Boxes where stage ``stage`` looks in the neighbour: (B*N, 5) rois, batch index
        first; clipped to ``img_wh`` (B, 1, 4: w, h, w, h of each image) when given."""
        glimpse = scale_boxes(boxes_xyxy.detach(), self.glimpse_scales[stage])
        if self.roi_source == 'matched':
            glimpse = self.matched(boxes_xyxy, neighbour, neighbour.boxes_xyxy, glimpse,
                                   own_scores)
        if img_wh is not None:
            glimpse = torch.minimum(glimpse.clamp(min=0), img_wh)
        return batched_rois(glimpse)

    def similarity(self, current: tuple, previous: tuple) -> Tensor:
        """(B, N) how alike each object's outputs of this stage and of the previous one are,
        each given as (embeds (B, N, D), class probabilities (B, N, K) or None, boxes
        (B, N, 4) x1y1x2y2): the cosine of the class distributions times the IoU of the
        boxes ('predictions'), the cosine of dE_i and dE_{i-1} ('embeds'), or one minus the
        largest change of a class probability ('scores')."""
        (embeds, probs, boxes), (prev_embeds, prev_probs, prev_boxes) = current, previous
        if self.stop_on == 'embeds':
            return F.cosine_similarity(embeds, prev_embeds, dim=-1)
        if self.stop_on == 'scores':
            return 1 - (probs - prev_probs).abs().amax(-1)
        cos = F.cosine_similarity(probs, prev_probs, dim=-1)
        return cos * bbox_overlaps(boxes, prev_boxes, is_aligned=True)

    @property
    def least_agreement(self) -> float:
        """The lowest agreement ``stop_on`` can give: 0 for 'scores' and 'predictions' (their
        similarities lie in [0, 1]), -1 for 'embeds' (a cosine); with a delta below it only
        the first stage runs, as every frame would stop there."""
        return -1.0 if self.stop_on == 'embeds' else 0.0

    @staticmethod
    def agreement(similarity: Tensor, scores: Optional[Tensor] = None) -> float:
        """A frame's agreement from its objects' similarities (B, N) in [-1, 1] and scores
        (B, N) in [0, 1] (None: all 1, the objects unweighted): each object's disagreement
        (1 - similarity) is weighted by its score and the least agreeing object decides,
        1 - max_n score_n * (1 - similarity_n). A frame stops only once every object it is
        confident about has settled, whatever its many background objects (a DETR's empty
        queries, R-CNN's background proposals) do; a mean over objects lets one object that
        still changes among settled ones stop the frame."""
        disagreement = 1 - similarity.detach().clamp(-1, 1)
        if scores is not None:
            disagreement = scores.detach().clamp(0, 1) * disagreement
        return float(1 - disagreement.max())


def pairwise_iou(boxes: Tensor, others: Tensor, eps: float = 1e-6) -> Tensor:
    """(B, N, M) IoU of x1y1x2y2 boxes (B, N, 4) and (B, M, 4): mmdet's ``bbox_overlaps``
    (mode 'iou', the same eps, the same operations, so the same numbers) on one (B, N, M)
    plane per coordinate instead of (B, N, M, 2) corner pairs: fewer ops, each on contiguous
    memory, for a computation whose CPU time is all per-op cost and memory traffic."""
    x1, y1, x2, y2 = boxes.unsqueeze(-2).unbind(-1)  # (B, N, 1) each
    ox1, oy1, ox2, oy2 = others.unsqueeze(-3).unbind(-1)  # (B, 1, M) each
    inter = ((torch.minimum(x2, ox2) - torch.maximum(x1, ox1)).clamp_(min=0)
             * (torch.minimum(y2, oy2) - torch.maximum(y1, oy1)).clamp_(min=0))
    union = (x2 - x1) * (y2 - y1) + (ox2 - ox1) * (oy2 - oy1) - inter
    return inter / union.clamp_(min=eps)


def scale_boxes(boxes: Tensor, factor: float) -> Tensor:
    """Scale x1y1x2y2 boxes (..., 4) about their centres."""
    centre = (boxes[..., :2] + boxes[..., 2:]) / 2
    half = (boxes[..., 2:] - boxes[..., :2]) * (factor / 2)
    return torch.cat([centre - half, centre + half], -1)
