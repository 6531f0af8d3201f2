"""Two-stage detectors (Faster R-CNN, Cascade R-CNN and other ``TwoStageDetector`` with an
RPN and a shared-FC bbox head) through mmdet's RPN head, RoI extractor and bbox head.

The objects are the top ``num_objects`` RPN proposals, not all of them (cost: a stage at
D = 1024 costs ~10 GFLOPs on 300 objects, ~3.5 on 100, and the base bbox head ~8 on 300
instead of ~28 on mmdet's 1000 test proposals). Per object:

    dE_0  the bbox head's shared-FC feature (ConvFCBBoxHead's shared convs/fcs, before fc_cls
          and fc_reg), e.g. 1024-d for Shared2FCBBoxHead
    C_0   its cls_score (fc_cls(dE_0)), background last
    B_0   the proposal regressed by the head for its best foreground class (Cascade's
          ``regress_by_class``), absolute x1y1x2y2 input pixels: ``to_xyxy`` is the identity

Cascade R-CNN runs its stages 0..S-2 on the objects as its own ``_refine_roi`` does; the last
cascade stage gives dE_0, C_0 and B_0 (its boxes are the cascade's final boxes). At prediction
the cascade's score ensemble is kept: the final logits are the mean of the earlier cascade
stages' logits and of the last logits (C_0 or an SSGA stage's), so an untrained SSGA stage
reproduces the cascade's own scores. Faster R-CNN is the case S = 1.

SSGA stages regress class-agnostic deltas on B_{i-1} with the head's own ``bbox_coder``
(DeltaXYWHBBoxCoder with its target means/stds), clipped to the image; their loss is the bbox
head's loss on targets from the detector's R-CNN assigner and sampler (the last cascade
stage's train_cfg for Cascade), applied to the boxes ``stage_targets`` names.
"""
import copy
import dataclasses
import functools
import math
from typing import Dict, List, Optional, Sequence, Tuple

import torch
import torch.nn.functional as F
from mmdet.models.roi_heads import CascadeRoIHead
from mmdet.models.roi_heads.bbox_heads import ConvFCBBoxHead
from mmdet.models.task_modules.coders import DeltaXYWHBBoxCoder
from mmdet.models.task_modules.samplers import (OHEMSampler, SamplingResult,
                                                ScoreHLRSampler)
from mmdet.models.utils import unpack_gt_instances
from mmdet.registry import TASK_UTILS
from mmdet.structures import DetDataSample
from mmdet.structures.bbox import bbox2roi, get_box_tensor
from mmengine.structures import InstanceData
from torch import Tensor, nn

from ..frame_objects import FrameObjects, batched_rois, take_rows
from ..roi_sampler import GatherRoIAlign
from .base import DetectorAdapter

STAGE_TARGETS = ('rois', 'stage_input')
WH_RATIO_CLIP = 16 / 1000  # DeltaXYWHBBoxCoder.decode's default, the one refine decodes with
MEMORY_BOXES = ('regressed', 'proposals', 'proposals_and_best')


class TwoStageAdapter(DetectorAdapter):
    """Args:
        detector: an mmdet ``TwoStageDetector`` with an RPN and a ``StandardRoIHead`` or
            ``CascadeRoIHead`` whose (last) bbox head is a ``ConvFCBBoxHead`` with shared fcs
            and no class/regression-specific convs or fcs (Shared2FC, Shared4Conv1FC), a
            softmax classifier and 4-d box deltas.
        num_objects (int): K, how many proposals (the RPN's best, after its NMS) become
            objects, in training and at test. When the RPN keeps at most K proposals
            (``test_cfg.rpn.max_per_img <= K``) the prediction without stages equals the
            base detector's own ``predict``; otherwise it equals the base detector run on
            those K proposals.
        stage_targets (str): which boxes the R-CNN assigner matches to the GT to label a
            stage's objects. 'stage_input' (default): B_{i-1}, Cascade R-CNN's per-stage
            labels, so a stage learns whether the box it refines covers an object.
            'rois': the boxes the base head classified (the proposals for Faster R-CNN), as
            the base classifier was trained, so a stage's scores keep the base's meaning
            and an untrained stage has the base's own loss; box targets are still encoded
            against B_{i-1}. A stage reads dE_0, the feature of the proposal, not of
            B_{i-1}; 'rois' avoids asking it for a new meaning of its scores, but on the
            ToyVID study it also gave up the degraded-frame gain (the report's ablation
            'rois_labels'), so it is an option, not the default.
        stage_iou_thrs (Sequence[float], optional): one IoU threshold per SSGA stage, the
            box overlap with a GT box from which stage i's object is foreground (below it
            background), as Cascade R-CNN raises its stages' thresholds (0.5, 0.6, 0.7): a
            later stage is then asked which of the boxes around an object are tight, so
            the score a frame reports ranks the well-placed duplicate first. None: every
            stage takes the R-CNN assigner's thresholds as they are.
        reembed_sampling_ratio (int, optional): RoIAlign samples per bin and axis when
            ``memory_entry`` embeds a frame's B_0 for the memory (``GatherRoIAlign``'s). None:
            as the base's RoI extractor, whose mmdet default 0 takes ceil(bin size) per axis
            and pads every box's bins to the largest box's count; 2 reads a fixed 2 x 2, an
            approximation of the same embedding (the study note measures it). Only with a
            ``memory_boxes`` that re-embeds.
        memory_boxes (str): which of a frame's boxes the memory keeps for the later frames'
            matching, and whose embeddings ``local_features='neighbour_embeds'`` reads; each
            kept box comes with the box head's embedding of that very box.
            'regressed': B_0, the boxes the frame reports, embedded anew by the box head
            (``memory_entry``), a second box-head pass per frame on ``num_objects`` RoIs, as
            costly as the base's own. 'proposals': the RoIs the box head classified, with
            dE_0, the embeddings it computed from them anyway: no extra pass, but the
            current boxes are matched against the neighbour's loose proposals, and on each
            ToyVID study dataset +SSGA finetuned this way lost degraded-frame accuracy
            against 'regressed' (the study note has the figures). 'proposals_and_best':
            the proposals with their dE_0, and beside them the B_0 of the
            ``reembed_objects`` best-scoring objects, embedded anew: the objects a later
            frame's detections are likely to be get their tight box, every background
            proposal still has a match, for a second box-head pass on a few RoIs only.
        reembed_objects (int, optional): K, how many best-scoring objects' B_0
            ``memory_boxes='proposals_and_best'`` re-embeds (required there, refused
            elsewhere).
    """

    def __init__(self, detector: nn.Module, num_objects: int = 300,
                 stage_targets: str = 'stage_input',
                 stage_iou_thrs: Optional[Sequence[float]] = None,
                 reembed_sampling_ratio: Optional[int] = None,
                 memory_boxes: str = 'regressed',
                 reembed_objects: Optional[int] = None):
        super().__init__(detector)
        if memory_boxes not in MEMORY_BOXES:
            raise ValueError(f'memory_boxes must be one of {MEMORY_BOXES}, got {memory_boxes!r}')
        if memory_boxes == 'proposals' and reembed_sampling_ratio is not None:
            raise ValueError(f'reembed_sampling_ratio={reembed_sampling_ratio} samples the '
                             f'boxes the memory re-embeds; memory_boxes=\'proposals\' '
                             f'embeds nothing anew')
        if (memory_boxes == 'proposals_and_best') != (reembed_objects is not None):
            raise ValueError(f'reembed_objects (K best-scoring B_0 re-embedded) goes with '
                             f'memory_boxes=\'proposals_and_best\' and only there; got '
                             f'memory_boxes={memory_boxes!r}, reembed_objects={reembed_objects}')
        if reembed_objects is not None and reembed_objects < 1:
            raise ValueError(f'reembed_objects must be >= 1, got {reembed_objects}')
        self.memory_boxes = memory_boxes
        self.reembed_objects = reembed_objects
        if stage_targets not in STAGE_TARGETS:
            raise ValueError(f'stage_targets must be one of {STAGE_TARGETS}, '
                             f'got {stage_targets!r}')
        self.stage_targets = stage_targets
        self.stage_iou_thrs = tuple(float(t) for t in (stage_iou_thrs or ()))
        if not all(0 < t < 1 for t in self.stage_iou_thrs):
            raise ValueError(f'stage_iou_thrs must lie in (0, 1), got {self.stage_iou_thrs}')
        if not getattr(detector, 'with_rpn', False):
            raise ValueError(f'{type(detector).__name__} has no rpn_head: TwoStageAdapter takes '
                             f'its objects from the RPN (precomputed proposals unsupported)')
        if num_objects < 1:
            raise ValueError(f'num_objects must be >= 1, got {num_objects}')
        self.num_objects = num_objects
        roi_head = detector.roi_head
        if isinstance(roi_head, CascadeRoIHead):
            self._stages = list(zip(roi_head.bbox_roi_extractor, roi_head.bbox_head))
            prefix = [f'roi_head.bbox_head.{s}.' for s in range(len(self._stages))]
            rcnn_train_cfg = roi_head.train_cfg[-1] if roi_head.train_cfg else None
        else:
            self._stages = [(roi_head.bbox_roi_extractor, roi_head.bbox_head)]
            prefix = ['roi_head.bbox_head.']
            rcnn_train_cfg = roi_head.train_cfg
        head = self.head
        check_bbox_head(head)
        # memory_entry's RoIs, once per frame: mmcv's CPU RoIAlign loops value by value, the
        # gather computes the same numbers at a fraction of its time (roi_sampler.py)
        extractor = self._stages[-1][0]
        unsupported = GatherRoIAlign.unsupported(extractor)
        if unsupported and reembed_sampling_ratio is not None:
            raise ValueError(f'reembed_sampling_ratio needs a RoI extractor that '
                             f'GatherRoIAlign computes: {unsupported}')
        self._box_roi_align = (None if unsupported else
                               GatherRoIAlign(extractor, reembed_sampling_ratio))
        self.embed_dims = head.shared_out_channels
        self.cls_out_channels = head.fc_cls.out_features  # num_classes + 1
        # The paper finetunes the classification heads: every cascade stage's fc_cls.
        self.classifier_modules = tuple(p + 'fc_cls' for p in prefix)

        # Stage targets (Cascade-style): the R-CNN assigner/sampler, with no GT boxes added
        # as proposals so that sampled indices stay indices of the N objects.
        self._rcnn_train_cfg = None
        if rcnn_train_cfg is not None:
            cfg = copy.deepcopy(rcnn_train_cfg)
            cfg.sampler.add_gt_as_proposals = False
            self._assigner = TASK_UTILS.build(cfg.assigner)
            self._stage_assigners = [
                TASK_UTILS.build(dict(cfg.assigner, pos_iou_thr=t, neg_iou_thr=t, min_pos_iou=t))
                for t in self.stage_iou_thrs]
            self._sampler = TASK_UTILS.build(cfg.sampler, default_args=dict(context=roi_head))
            if isinstance(self._sampler, (OHEMSampler, ScoreHLRSampler)):
                raise ValueError(f'{type(self._sampler).__name__} ranks RoIs by the base '
                                 f'head\'s loss; SSGA stage targets need a sampler without '
                                 f'features (e.g. RandomSampler)')
            self._rcnn_train_cfg = cfg

    @property
    def head(self) -> ConvFCBBoxHead:
        """The (last cascade stage's) bbox head: embedding, classifier, coder, loss, NMS."""
        return self._stages[-1][1]

    @property
    def base_classifier(self) -> nn.Linear:
        return self.head.fc_cls

    # ---------------------------------------------------------------- base objects
    def frame_objects(self, feats: Tuple[Tensor, ...], data_samples: List[DetDataSample],
                      with_loss: bool = False) -> Tuple[FrameObjects, Optional[Dict]]:
        """RPN proposals -> top ``num_objects`` -> the R-CNN head(s) on them.

        With ``with_loss`` the detector's own RPN and RoI losses, exactly as
        ``TwoStageDetector.loss`` computes them; the objects are then the top proposals of
        that same RPN pass (its ``train_cfg.rpn_proposal``), otherwise of
        ``rpn_head.predict`` (its ``test_cfg.rpn``).
        """
        rpn_results, losses = self.rpn_proposals(feats, data_samples, with_loss)
        proposals = [r.bboxes for r in rpn_results]  # roi_head.loss pops them
        if with_loss:
            losses.update(self.detector.roi_head.loss(feats, rpn_results, data_samples))
        metas = [s.metainfo for s in data_samples]
        return self.objects(feats, proposals, metas), losses

    def rpn_proposals(self, feats: Tuple[Tensor, ...], data_samples: List[DetDataSample],
                      with_loss: bool = False,
                      training: bool = False) -> Tuple[List[InstanceData], Optional[Dict]]:
        """The RPN's proposals per image (score-sorted, after its NMS), in input pixels:
        ``rpn_head.predict`` (its ``test_cfg.rpn``), or with ``training`` the proposals it
        gives in training (``train_cfg.rpn_proposal``). With ``with_loss`` (training) also
        the RPN's own losses (``rpn_`` keys), exactly as ``TwoStageDetector.loss`` computes
        them, and the proposals of that same pass."""
        det = self.detector
        if not (training or with_loss):
            return det.rpn_head.predict(feats, data_samples, rescale=False), None
        proposal_cfg = det.train_cfg.get('rpn_proposal', det.test_cfg.rpn)
        if not with_loss:
            return det.rpn_head.predict_by_feat(
                *det.rpn_head(feats), batch_img_metas=[s.metainfo for s in data_samples],
                cfg=proposal_cfg, rescale=False), None
        rpn_data_samples = copy.deepcopy(data_samples)
        for sample in rpn_data_samples:  # the RPN is class-agnostic
            sample.gt_instances.labels = torch.zeros_like(sample.gt_instances.labels)
        losses, rpn_results = det.rpn_head.loss_and_predict(
            feats, rpn_data_samples, proposal_cfg=proposal_cfg)
        for key in list(losses):
            if 'loss' in key and 'rpn' not in key:
                losses[f'rpn_{key}'] = losses.pop(key)
        return rpn_results, losses

    def objects(self, feats: Tuple[Tensor, ...], proposals: List[Tensor],
                metas: List[dict]) -> FrameObjects:
        """The R-CNN head(s) on the first ``num_objects`` of each image's score-sorted
        proposals (M_b, 4); a batch is padded to the largest count by repeating an image's
        last proposal (or a zero box), marked invalid in ``state['valid']`` (and True in
        ``state['padding']``, None when nothing pads)."""
        counts = [min(len(p), self.num_objects) for p in proposals]
        n = max(max(counts), 1)
        padded, valid = [], []
        for p, c in zip(proposals, counts):
            p = get_box_tensor(p)[:c]
            filler = p[-1:] if c else p.new_zeros(1, 4)
            padded.append(torch.cat([p, filler.expand(n - c, 4)]))
            valid.append(torch.arange(n, device=p.device) < c)
        b = len(proposals)
        rois = bbox2roi(padded)  # (B*N, 5)
        shapes = [m['img_shape'] for m in metas]  # (h, w) of each image before padding
        # (B, 1, 4): w, h, w, h of each image, what boxes are clipped to
        img_wh = rois.new_tensor([[[s[1], s[0], s[1], s[0]]] for s in shapes])
        logit_sum = None
        for stage, (_, head) in enumerate(self._stages[:-1]):  # Cascade's _refine_roi
            cls_score, bbox_pred = head(self._roi_feats(stage, feats, rois))
            logit_sum = cls_score if logit_sum is None else logit_sum + cls_score
            boxes = self._regress(head, rois, cls_score, bbox_pred, n, metas, img_wh)
            rois = torch.cat([rois[:, :1], boxes.flatten(0, 1)], 1)

        head = self.head
        embeds = shared_fc_features(head, self._roi_feats(len(self._stages) - 1, feats, rois))
        cls_score, bbox_pred = head.fc_cls(embeds), head.fc_reg(embeds)
        ensemble = cls_score if logit_sum is None else (logit_sum + cls_score) / len(self._stages)
        boxes = self._regress(head, rois, ensemble, bbox_pred, n, metas, img_wh)
        state = dict(
            rois=rois[:, 1:].view(b, n, 4), base_deltas=bbox_pred.view(b, n, -1),
            logit_sum=None if logit_sum is None else logit_sum.view(b, n, -1),
            valid=torch.stack(valid), img_shapes=shapes, img_wh=img_wh,
            # (B, N) True for the objects that only pad the batch; None when none does,
            # known from the counts without looking at a tensor
            padding=None if all(c == n for c in counts) else ~torch.stack(valid))
        logits = cls_score.view(b, n, -1)
        return FrameObjects(feats=tuple(feats), embeds=embeds.view(b, n, -1), boxes=boxes,
                            boxes_xyxy=boxes, logits=logits, scores=self.scores(logits),
                            state=state)

    @staticmethod
    def _regress(head: ConvFCBBoxHead, rois: Tensor, cls_score: Tensor, bbox_pred: Tensor,
                 n: int, metas: List[dict], img_wh: Tensor) -> Tensor:
        """(B*N, 5) rois regressed by the deltas of their best foreground class, clipped:
        (B, N, 4), without gradient (Cascade R-CNN refines its rois under no_grad). The
        head's ``regress_by_class`` of each image; with mmdet's DeltaXYWHBBoxCoder the same
        numbers for the whole batch at once (``decode_xywh_deltas``), a few ops instead of
        the coder's per-image dozens."""
        labels = cls_score[:, :-1].argmax(1)
        if type(head.bbox_coder) is not DeltaXYWHBBoxCoder:
            return torch.stack([
                get_box_tensor(head.regress_by_class(r[:, 1:], lab, d, meta)) for r, lab, d, meta
                in zip(rois.split(n), labels.split(n), bbox_pred.split(n), metas)]).detach()
        if not head.reg_class_agnostic:  # the best class's 4 deltas of each roi
            offsets = torch.arange(len(labels), device=labels.device) * head.num_classes
            bbox_pred = bbox_pred.reshape(-1, 4).index_select(0, offsets + labels)
        return decode_xywh_deltas(head.bbox_coder, rois[:, 1:].view(-1, n, 4),
                                  bbox_pred.view(-1, n, 4), img_wh).detach()

    def roi_features(self, feats: Tuple[Tensor, ...], rois: Tensor) -> Tensor:
        """(R, 5) rois -> (R, C, S, S), the RoI features the (last) bbox head reads."""
        return self._roi_feats(len(self._stages) - 1, feats, rois)

    embeds_rois = True

    def embed_rois(self, roi_feats: Tensor) -> Tensor:
        """(M, C, S, S) -> (M, D): the (last) bbox head's shared part, as it embeds dE_0."""
        roi_head = self.detector.roi_head
        if roi_head.with_shared_head:
            roi_feats = roi_head.shared_head(roi_feats)
        return shared_fc_features(self.head, roi_feats)

    def memory_entry(self, frame: FrameObjects, keep: Optional[Tensor] = None,
                     embeds: bool = False, scores: bool = False
                     ) -> Tuple[Tensor, Optional[Tensor], Optional[Tensor]]:
        """The boxes the memory keeps (``memory_boxes``): B_0 ('regressed'), the proposals
        ('proposals'), or the proposals and then the B_0 of the ``reembed_objects``
        best-scoring objects ('proposals_and_best'); ``keep`` (B, K) picks the objects
        whose B_0 or proposal stays (the best objects' B_0 stay either way). Each box's
        embedding is the box head's of that very box: dE_0 describes the head's input RoI
        (the proposal), not the B_0 regressed from it, so a kept B_0 is embedded anew by the
        same head (``embed_rois``), one RoI pass per frame on the boxes it keeps; a
        proposal keeps its dE_0. A score is the object's, a proposal's and its B_0's
        alike (the object the head scored from that proposal)."""
        if self.memory_boxes == 'regressed':
            boxes, _, kept_scores = super().memory_entry(frame, keep, scores=scores)
            return boxes, self.embed_boxes(frame, boxes) if embeds else None, kept_scores
        # the proposals as the frame's boxes, each with its dE_0 and its object's score
        entry = super().memory_entry(dataclasses.replace(frame, boxes_xyxy=frame.state['rois']),
                                     keep, embeds, scores)
        if self.memory_boxes == 'proposals':
            return entry
        all_scores = frame.scores.detach()
        best = all_scores.topk(min(self.reembed_objects, all_scores.shape[1]), dim=1).indices
        best_boxes = take_rows(frame.boxes_xyxy, best).detach()
        best_entry = (best_boxes, self.embed_boxes(frame, best_boxes) if embeds else None,
                      torch.gather(all_scores, 1, best) if scores else None)
        return tuple(None if kept is None else torch.cat([kept, more], 1)
                     for kept, more in zip(entry, best_entry))

    def embed_boxes(self, frame: FrameObjects, boxes: Tensor) -> Tensor:
        """(B, M, 4) input-pixel boxes -> (B, M, D) their box-head embeddings on the frame's
        features, without gradient."""
        b, n, _ = boxes.shape
        with torch.no_grad():
            rois = batched_rois(boxes.detach())
            if self._box_roi_align is None:
                roi_feats = self.roi_features(frame.feats, rois)
            else:
                roi_feats = self._box_roi_align(frame.feats, rois)
            return self.embed_rois(roi_feats).view(b, n, -1)

    def _roi_feats(self, stage: int, feats: Tuple[Tensor, ...], rois: Tensor) -> Tensor:
        extractor = self._stages[stage][0]
        x = extractor(feats[:extractor.num_inputs], rois)
        roi_head = self.detector.roi_head
        if roi_head.with_shared_head:  # StandardRoIHead's C4 res5 (Cascade has none)
            x = roi_head.shared_head(x)
        return x

    # ---------------------------------------------------------------- boxes and scores
    def to_xyxy(self, boxes: Tensor, frame: FrameObjects) -> Tensor:
        return boxes

    def refine(self, boxes: Tensor, deltas: Tensor, alpha: float, frame: FrameObjects) -> Tensor:
        """B_i = decode(B_{i-1}, delta_i) with the bbox head's coder, clipped to the image.
        The boxes live in delta space, where B_i = N_box(dE_i) + alpha * B_{i-1} has no
        meaning for alpha != 1: it is refused."""
        if alpha != 1.0:
            raise ValueError(f'alpha={alpha}: two-stage boxes are refined by decoding deltas '
                             f'(DeltaXYWHBBoxCoder), where only alpha=1.0 has a meaning')
        coder = self.head.bbox_coder
        if type(coder) is DeltaXYWHBBoxCoder:
            return decode_xywh_deltas(coder, boxes, deltas, frame.state['img_wh'])
        return torch.stack([get_box_tensor(coder.decode(b, d, max_shape=shape))
                            for b, d, shape in zip(boxes, deltas, frame.state['img_shapes'])])

    def scores(self, logits: Tensor) -> Tensor:
        """Best foreground softmax probability of these logits alone (for Cascade without the
        ensemble of ``predict``: these scores only weigh objects in the stop criterion)."""
        return logits.softmax(-1)[..., :-1].max(-1).values

    def class_probs(self, logits: Tensor) -> Tensor:
        """Softmax over the classes and background (of these logits alone, as ``scores``)."""
        return logits.softmax(-1)

    # ---------------------------------------------------------------- loss and results
    def stage_loss(self, stage: dict, frame: FrameObjects,
                   data_samples: List[DetDataSample], index: int = 0) -> Dict[str, Tensor]:
        """The bbox head's loss (loss_cls, acc, loss_bbox) of stage ``index`` (from 0) on the
        objects the R-CNN sampler draws after assigning GT to the ``stage_targets`` boxes (at
        ``stage_iou_thrs[index]`` when given); regression targets are
        encoded against B_{i-1}, the boxes the stage's deltas apply to. Class-specific heads
        get the class-agnostic deltas repeated for every class (the loss reads the GT
        class's copy)."""
        if self._rcnn_train_cfg is None:
            raise ValueError('the detector has no train_cfg.rcnn: stage losses need its '
                             'assigner and sampler')
        assigner = self._stage_assigners[index] if self._stage_assigners else self._assigner
        head = self.head
        logits, deltas, prev = stage['logits'], stage['deltas'], stage['prev_boxes']
        labelled = frame.state['rois'] if self.stage_targets == 'rois' else prev
        gts, gts_ignore, _ = unpack_gt_instances(data_samples)
        n = prev.shape[1]
        sampling_results, picked = [], []
        for b in range(len(data_samples)):
            idx = frame.state['valid'][b].nonzero()[:, 0]
            assigned = assigner.assign(InstanceData(priors=labelled[b, idx]), gts[b],
                                       gts_ignore[b])
            drawn = self._sampler.sample(assigned, InstanceData(priors=labelled[b, idx]), gts[b])
            # the same draw, its targets encoded against B_{i-1}
            sampling_results.append(SamplingResult(
                drawn.pos_inds, drawn.neg_inds, prev[b, idx], gts[b].bboxes, assigned,
                prev.new_zeros(len(idx), dtype=torch.uint8)))
            picked.append(b * n + idx[torch.cat([drawn.pos_inds, drawn.neg_inds])])
        picked = torch.cat(picked)
        targets = head.get_targets(sampling_results, self._rcnn_train_cfg)
        bbox_pred = deltas.flatten(0, 1)[picked]
        if not head.reg_class_agnostic:
            bbox_pred = bbox_pred.repeat(1, head.num_classes)
        rois = bbox2roi([r.priors for r in sampling_results])
        return head.loss(logits.flatten(0, 1)[picked], bbox_pred, rois, *targets)

    def predict(self, logits: Tensor, boxes: Tensor, deltas: Optional[Tensor],
                frame: FrameObjects, data_samples: List[DetDataSample],
                rescale: bool = True) -> List[InstanceData]:
        """The bbox head's ``_predict_by_feat_single`` (softmax, rescale, multi-class NMS,
        score_thr, max_per_img of the detector's test_cfg.rcnn) on the valid objects.

        Scores: the logits, averaged with the earlier cascade stages' (Cascade R-CNN's own
        ensemble). Boxes: with ``deltas`` None (no stage ran) the base head's own class-wise
        deltas on its input rois, so the result is the base detector's; after a stage the
        stage's class-agnostic box B_i, shared by all classes as for Cascade's
        class-agnostic heads (a class-specific head's non-best classes then take the
        best class's box).
        """
        head = self.head
        logit_sum = frame.state['logit_sum']
        if logit_sum is not None:
            logits = (logit_sum + logits) / len(self._stages)
        results = []
        for b, sample in enumerate(data_samples):
            # a boolean mask costs a sync and a copy per tensor: only where something pads
            keep = slice(None) if frame.state['padding'] is None else frame.state['valid'][b]
            if deltas is None:
                rois, bbox_pred = frame.state['rois'][b, keep], frame.state['base_deltas'][b, keep]
            else:
                rois, bbox_pred = boxes[b, keep], None  # already decoded and clipped
            rois = F.pad(rois, (1, 0), value=b)  # the batch index first
            results.append(head._predict_by_feat_single(
                rois, logits[b, keep], bbox_pred, sample.metainfo, rescale=rescale,
                rcnn_test_cfg=self.detector.roi_head.test_cfg))
        return results


def decode_xywh_deltas(coder: DeltaXYWHBBoxCoder, boxes: Tensor, deltas: Tensor,
                       img_wh: Tensor) -> Tensor:
    """(B, N, 4) x1y1x2y2 boxes moved by (B, N, 4) class-agnostic deltas and clipped to each
    image (``img_wh`` (B, 1, 4): w, h, w, h): ``coder.decode(boxes[b], deltas[b],
    max_shape=...)`` of every image at once, mmdet's ``delta2bbox`` operation by operation
    (the same numbers): one stage's box conversion without the per-image calls and the
    conversions of the coder's tuples and box types, most of its ops on the CPU."""
    d = deltas * coder_constant(tuple(coder.stds), deltas.dtype, deltas.device)
    if any(coder.means):  # + 0 changes no number
        d = d + coder_constant(tuple(coder.means), deltas.dtype, deltas.device)
    low, high = boxes.split(2, -1)  # x1y1, x2y2: one op for both halves
    dxy, dwh = d.split(2, -1)
    pxy = (low + high) * 0.5
    pwh = high - low
    dxy_wh = pwh * dxy
    max_ratio = abs(math.log(WH_RATIO_CLIP))
    if coder.add_ctr_clamp:
        dxy_wh = dxy_wh.clamp(min=-coder.ctr_clamp, max=coder.ctr_clamp)
        dwh = dwh.clamp(max=max_ratio)
    else:
        dwh = dwh.clamp(min=-max_ratio, max=max_ratio)
    gxy = pxy + dxy_wh
    half = pwh * dwh.exp() * 0.5
    decoded = torch.cat([gxy - half, gxy + half], -1)
    if coder.clip_border:
        decoded = torch.minimum(decoded.clamp(min=0), img_wh)
    return decoded


@functools.lru_cache(maxsize=16)
def coder_constant(values: Tuple[float, ...], dtype: torch.dtype,
                   device: torch.device) -> Tensor:
    """A coder's target means or stds as a tensor, made once per dtype and device instead of
    at every decoding (never written to)."""
    return torch.tensor(values, dtype=dtype, device=device)


def check_bbox_head(head: nn.Module) -> None:
    """Refuse bbox heads whose classifier does not read one flat shared feature, or whose
    scores or deltas the adapter would misread."""
    name = type(head).__name__
    if not isinstance(head, ConvFCBBoxHead):
        raise TypeError(f'{name}: TwoStageAdapter needs a ConvFCBBoxHead (e.g. '
                        f'Shared2FCBBoxHead) whose shared-FC feature is the object embedding')
    branches = (head.num_cls_convs, head.num_cls_fcs, head.num_reg_convs, head.num_reg_fcs)
    if head.num_shared_fcs == 0 or any(branches):
        raise ValueError(f'{name}: the object embedding is the shared-FC feature that fc_cls '
                         f'and fc_reg both read; this head has num_shared_fcs='
                         f'{head.num_shared_fcs} and cls/reg-specific convs/fcs {branches}')
    if not (head.with_cls and head.with_reg):
        raise ValueError(f'{name}: needs both a classifier and a box regressor')
    if head.custom_cls_channels or getattr(head.loss_cls, 'use_sigmoid', False):
        raise ValueError(f'{name}: only softmax classifiers with a background column are '
                         f'supported (loss_cls {type(head.loss_cls).__name__} has custom '
                         f'channels or sigmoid scores)')
    if head.bbox_coder.encode_size != 4 or head.predict_box_type != 'hbox':
        raise ValueError(f'{name}: needs 4-d horizontal-box deltas (bbox_coder '
                         f'{type(head.bbox_coder).__name__})')


def shared_fc_features(head: ConvFCBBoxHead, x: Tensor) -> Tensor:
    """(M, C, S, S) RoI features -> (M, D), the shared part of ``ConvFCBBoxHead.forward``
    (shared convs, optional avg pool, flatten, shared fcs with ReLU), by its own modules."""
    x = shared_fc_input(head, x)
    for fc in head.shared_fcs:
        x = head.relu(fc(x))
    return x


def shared_fc_input(head: ConvFCBBoxHead, x: Tensor) -> Tensor:
    """(M, C, S, S) RoI features -> (M, F), what the head's first shared fc reads (after its
    shared convs and optional avg pool, flattened): where methods that act between the
    shared fcs (SELSA) take over."""
    for conv in head.shared_convs:
        x = conv(x)
    if head.with_avg_pool:
        x = head.avg_pool(x)
    return x.flatten(1)
