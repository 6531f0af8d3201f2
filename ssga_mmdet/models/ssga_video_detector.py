"""SSGA-Net around any mmdet DETR-family or two-stage detector.

Training: a key frame and l past frames (``PastRefFrameSample`` + ``PackTrackInputs``); the
base detector runs once per distinct frame, the stages refine the key frame's objects with
the references in stage order, every stage is supervised with the base detector's own loss.
Inference: online, one frame at a time in video order; a frame's features go into
``self.memory`` after it is detected and serve the next l frames.
"""
import copy
import random
from typing import Dict, List, Optional, Sequence, Tuple

import torch
from mmdet.models.detectors import DetectionTransformer, TwoStageDetector
from mmdet.registry import MODELS
from mmdet.structures import DetDataSample, TrackDataSample
from mmengine.config import Config, ConfigDict
from mmengine.hub import get_config
from mmengine.model import BaseModel
from torch import Tensor

from ..stage_order import STAGE_ORDERS
from .adapters import DETRFamilyAdapter, DetectorAdapter, TwoStageAdapter
from .adapters.base import unfrozen_parameter_names
from .checkpoint_mapping import prepare_wrapper_state_dict
from .frame_memory import FrameMemory
from .frame_objects import NeighbourFrame


def build_adapter(detector, **options) -> DetectorAdapter:
    """The family adapter for ``detector``'s class, with its own ``options``."""
    if isinstance(detector, DetectionTransformer):
        return DETRFamilyAdapter(detector, **options)
    if isinstance(detector, TwoStageDetector):
        return TwoStageAdapter(detector, **options)
    raise TypeError(f'SSGAVideoDetector wraps DETR-family (DetectionTransformer) and two-stage '
                    f'(TwoStageDetector) detectors, not {type(detector).__name__}')


def resolve_detector_cfg(detector: dict) -> ConfigDict:
    """A detector config, or ``dict(config='mmdet::...py' or a file path, **overrides)``: the
    ``model`` of that config file with ``overrides`` merged in (mmengine's rules, ``_delete_``
    included). The second form lets an SSGA config take a detector from a config file that
    also defines datasets, which mmengine forbids listing beside another dataset base."""
    detector = copy.deepcopy(dict(detector))
    source = detector.pop('config', None)
    if source is None:
        return ConfigDict(detector)
    cfg = get_config(source) if '::' in source else Config.fromfile(source)
    if 'model' not in cfg:
        raise KeyError(f'detector config {source} defines no model')
    cfg.merge_from_dict(dict(model=detector))
    return ConfigDict(cfg.model.to_dict())


def track_preprocessor_cfg(detector: dict) -> dict:
    """The wrapper's data preprocessor: the base detector's own mean/std/padding settings,
    batching T frames per sample (mmdet's ``TrackDataPreprocessor``)."""
    cfg = dict(detector.get('data_preprocessor') or {})
    cfg.pop('batch_augments', None)  # they assume T = 1
    cfg['type'] = 'mmdet.TrackDataPreprocessor'
    return cfg


@MODELS.register_module()
class SSGAVideoDetector(BaseModel):
    """Args:
        detector (dict): any mmdet DETR-family or two-stage detector config, or
            ``dict(config=PATH, **overrides)`` to take it from a config file (see
            ``resolve_detector_cfg``).
        ssga_head (dict): a ``StepwiseGLAHead`` config; ``embed_dims`` and
            ``cls_out_channels`` default to the detector's.
        frozen_detector (bool): freeze the base detector's weights, as the paper does when
            finetuning on video.
        unfrozen_detector_modules (Sequence[str], optional): detector submodules left
            trainable when frozen; None means its classification heads (the paper's recipe),
            ``[]`` freezes everything.
        stage_order (str): the sampling function S at test time: 'descending' | 'ascending'
            | 'random'; use the same as the training pipeline's ``PastRefFrameSample``.
        adapter (dict, optional): options of the family adapter, e.g. ``num_objects`` (how
            many RPN proposals a two-stage detector's stages refine).
        data_preprocessor (dict, optional): defaults to ``track_preprocessor_cfg(detector)``.
    """

    def __init__(self,
                 detector: dict,
                 ssga_head: dict,
                 frozen_detector: bool = True,
                 unfrozen_detector_modules: Optional[Sequence[str]] = None,
                 stage_order: str = 'descending',
                 adapter: Optional[dict] = None,
                 data_preprocessor: Optional[dict] = None,
                 init_cfg=None):
        if stage_order not in STAGE_ORDERS:
            raise ValueError(f'stage_order must be one of {STAGE_ORDERS}, got {stage_order!r}')
        detector = resolve_detector_cfg(detector)  # ConfigDict: mmdet reads train_cfg.rpn
        if data_preprocessor is None:
            data_preprocessor = track_preprocessor_cfg(detector)
        detector.pop('data_preprocessor', None)  # frames arrive preprocessed by the wrapper
        super().__init__(data_preprocessor=data_preprocessor, init_cfg=init_cfg)
        self.detector = MODELS.build(detector)
        self.adapter = build_adapter(self.detector, **(adapter or {}))
        head = dict(ssga_head)
        head.setdefault('type', 'StepwiseGLAHead')
        head.setdefault('embed_dims', self.adapter.embed_dims)
        head.setdefault('cls_out_channels', self.adapter.cls_out_channels)
        self.ssga_head = MODELS.build(head)
        self.stage_order = stage_order
        self.memory = FrameMemory(self.ssga_head.num_stages)
        self.stages_used: List[int] = []  # per predicted frame; read by DynamicStopHook

        self.frozen_detector = frozen_detector
        trainable = []
        if frozen_detector:
            modules = (self.adapter.classifier_modules if unfrozen_detector_modules is None
                       else unfrozen_detector_modules)
            trainable = set(unfrozen_parameter_names(self.detector, modules))
            for name, param in self.detector.named_parameters():
                param.requires_grad_(name in trainable)
        self.trains_detector = not frozen_detector or bool(trainable)

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys,
                              unexpected_keys, error_msgs):
        """Accept a plain checkpoint of the base detector, as mmdet writes it for the
        detector alone (``backbone.…``, ``bbox_head.…``): its keys are moved under
        ``detector.``. Since mmengine loads non-strictly, a checkpoint that would leave any
        backbone or neck weight unloaded is refused here instead of training from random
        weights; what else will not load (e.g. a classifier whose class count differs) is
        logged by name and left to training. See ``checkpoint_mapping``."""
        prepare_wrapper_state_dict(self, state_dict, prefix)
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys,
                                      unexpected_keys, error_msgs)

    def train(self, mode: bool = True):
        super().train(mode)
        if not self.trains_detector:
            # Wholly frozen: a fixed function, no dropout or BN updates. When some of it
            # trains it stays in train mode, which mmdet heads need to compute their loss
            # (their backbones keep BN frozen through norm_eval).
            self.detector.eval()
        return self

    def forward(self, inputs: Tensor, data_samples: Optional[List[TrackDataSample]] = None,
                mode: str = 'tensor'):
        """inputs: (N, T, 3, H, W) from ``TrackDataPreprocessor``."""
        if mode == 'loss':
            return self.loss(inputs, data_samples)
        if mode == 'predict':
            return self.predict(inputs, data_samples)
        if mode == 'tensor':
            return self._forward(inputs, data_samples)
        raise RuntimeError(f'Invalid mode "{mode}". Only supports loss, predict and tensor mode')

    # ---------------------------------------------------------------- training
    def loss(self, inputs: Tensor, data_samples: List[TrackDataSample]) -> Dict[str, Tensor]:
        key_samples, frame, base_losses, neighbours = self._key_and_neighbours(
            inputs, data_samples, with_loss=self.trains_detector)
        losses = {f'base.{k}': v for k, v in (base_losses or {}).items()}
        for i, out in enumerate(self.ssga_head(frame, neighbours, self.adapter)):
            stage_losses = self.adapter.stage_loss(out, frame, key_samples)
            losses.update({f's{i + 1}.{k}': v for k, v in stage_losses.items()})
        return losses

    def _forward(self, inputs: Tensor, data_samples: List[TrackDataSample]) -> Tuple[dict, ...]:
        """Every stage's raw outputs for the key frames (no post-processing, no memory)."""
        _, frame, _, neighbours = self._key_and_neighbours(inputs, data_samples)
        return tuple(self.ssga_head(frame, neighbours, self.adapter))

    def _key_and_neighbours(self, inputs: Tensor, data_samples: List[TrackDataSample],
                            with_loss: bool = False):
        """Run the base detector once per distinct frame of a training batch.

        Returns the key frames' samples, their ``FrameObjects`` (batch N), the base losses
        (with ``with_loss``) and one ``NeighbourFrame`` (batch N) per stage. A reference that
        is a padding copy of its key frame reuses the key frame's features.
        """
        n = len(data_samples)
        key_idx = [self._key_index(track) for track in data_samples]
        ref_idx = [list(track.metainfo.get('ref_frames_inds', [])) for track in data_samples]
        num_refs = {len(r) for r in ref_idx}
        if num_refs != {self.ssga_head.num_stages}:
            raise ValueError(
                f'each sample needs {self.ssga_head.num_stages} reference frames (one per '
                f'stage; PastRefFrameSample(num_ref_frames=...)), got {sorted(num_refs)}')
        key_samples = [track[k] for track, k in zip(data_samples, key_idx)]
        key_inputs = inputs[torch.arange(n), torch.tensor(key_idx)]
        with torch.set_grad_enabled(torch.is_grad_enabled() and self.trains_detector):
            frame, base_losses = self.adapter.frame_objects(
                self.adapter.extract_feat(key_inputs), key_samples, with_loss=with_loss)

        # (sample, reference position) pairs whose image differs from their key frame
        todo = [(b, r) for b in range(n) for r in ref_idx[b]
                if data_samples[b][r].img_id != key_samples[b].img_id]
        computed = {}
        if todo:
            with torch.no_grad():
                ref_inputs = inputs[torch.tensor([b for b, _ in todo]),
                                    torch.tensor([r for _, r in todo])]
                ref_samples = [data_samples[b][r] for b, r in todo]
                ref_feats = self.adapter.extract_feat(ref_inputs)
                if self.ssga_head.roi_source == 'matched':
                    ref_boxes = self.adapter.frame_objects(ref_feats, ref_samples)[0].boxes_xyxy
                else:  # glimpses need only the references' features
                    ref_boxes = ref_feats[0].new_zeros(len(todo), 0, 4)
            for k, pair in enumerate(todo):
                computed[pair] = ([f[k] for f in ref_feats[:self.ssga_head.num_levels]],
                                  ref_boxes[k])

        key_levels = [f.detach() for f in frame.feats[:self.ssga_head.num_levels]]
        neighbours = []
        for stage in range(self.ssga_head.num_stages):
            per_sample = [computed.get((b, ref_idx[b][stage]),
                                       ([f[b] for f in key_levels], frame.boxes_xyxy[b].detach()))
                          for b in range(n)]
            feats = tuple(torch.stack([s[0][lv] for s in per_sample])
                          for lv in range(len(key_levels)))
            boxes = _stack_padded([s[1] for s in per_sample])
            neighbours.append(NeighbourFrame(feats, boxes))
        return key_samples, frame, base_losses, neighbours

    @staticmethod
    def _key_index(track: TrackDataSample) -> int:
        keys = track.metainfo.get('key_frames_inds')
        if not keys or len(keys) != 1:
            raise ValueError(f'a training sample needs exactly one key frame (key_frame_flags '
                             f'from PastRefFrameSample), got key_frames_inds={keys}')
        return keys[0]

    # ---------------------------------------------------------------- inference
    def predict(self, inputs: Tensor, data_samples: List[TrackDataSample],
                rescale: bool = True) -> List[TrackDataSample]:
        """Online detection of the frames of one video, in the order given.

        inputs (1, T, 3, H, W): T = 1 in the usual frame-by-frame test loop; T > 1 detects a
        clip causally, exactly as T calls with one frame each would. Each frame's
        ``pred_instances`` (bboxes, scores, labels) is set on its ``DetDataSample``.
        """
        if len(data_samples) != 1:
            raise ValueError(f'online inference takes one video per batch, got a batch of '
                             f'{len(data_samples)}: set the test dataloader batch_size=1')
        track = data_samples[0]
        for t in range(len(track)):
            track[t].pred_instances = self.predict_frame(inputs[0, t:t + 1], track[t], rescale)
        return data_samples

    def predict_frame(self, image: Tensor, data_sample: DetDataSample, rescale: bool = True):
        """Detect one preprocessed frame (1, 3, H, W) and remember it for the next ones."""
        meta = data_sample.metainfo
        if meta.get('frame_id') is None:
            raise ValueError(f'{meta.get("img_path", "frame")}: no frame_id; online inference '
                             f'needs video_id and frame_id for every frame')
        video_id, frame_id = meta.get('video_id'), int(meta['frame_id'])
        self.memory.start_frame(video_id, frame_id)
        frame, _ = self.adapter.frame_objects(self.adapter.extract_feat(image), [data_sample])
        current = NeighbourFrame.of(frame, frame_id, self.ssga_head.num_levels)
        rng = random.Random(f'{video_id}/{frame_id}') if self.stage_order == 'random' else None
        neighbours = self.memory.neighbours(current, self.ssga_head.test_stages,
                                            self.stage_order, rng)
        outputs = self.ssga_head(frame, neighbours, self.adapter, delta=self.ssga_head.delta)
        final = outputs[-1] if outputs else dict(logits=frame.logits, boxes=frame.boxes,
                                                 deltas=None)
        results = self.adapter.predict(final['logits'], final['boxes'], final['deltas'], frame,
                                       [data_sample], rescale)[0]
        self.memory.push(current)
        self.stages_used.append(len(outputs))
        return results


def _stack_padded(boxes: List[Tensor]) -> Tensor:
    """Stack (M_b, 4) box sets into (B, max M_b, 4), repeating each set's last box (sets are
    only read for their best IoU, so a repeated box changes nothing)."""
    m = max(len(b) for b in boxes)
    if all(len(b) == m for b in boxes):
        return torch.stack(boxes)
    return torch.stack([torch.cat([b, b[-1:].expand(m - len(b), 4)]) if len(b) else
                        b.new_zeros(m, 4) for b in boxes])
