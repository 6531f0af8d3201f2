"""What an online video detector built around an mmdet detector does whatever its method:
build and (partly) freeze the base detector, load its plain checkpoints, split a training
clip into its key frame and past references, and detect a video frame by frame with a
per-video memory of past frames. A method (SSGA, SELSA) says what a frame leaves in the
memory and how a key frame uses its references.
"""
import copy
from abc import abstractmethod
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import torch
from mmdet.registry import MODELS
from mmdet.structures import DetDataSample, TrackDataSample
from mmengine.config import Config, ConfigDict
from mmengine.hub import get_config
from mmengine.model import BaseModel
from mmengine.structures import InstanceData
from torch import Tensor

from ...stage_order import STAGE_ORDERS
from .adapters import build_adapter
from .adapters.base import unfrozen_parameter_names
from .checkpoint_mapping import prepare_wrapper_state_dict
from .frame_memory import FrameMemory


def resolve_detector_cfg(detector: dict) -> ConfigDict:
    """A detector config, or ``dict(config='mmdet::...py' or a file path, **overrides)``: the
    ``model`` of that config file with ``overrides`` merged in (mmengine's rules, ``_delete_``
    included). The second form lets a video config take a detector from a config file that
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


@dataclass
class TrainingClip:
    """A training batch of N clips, each a key frame and its past references in stage order.

    key_inputs: (N, 3, H, W); key_samples: their N ``DetDataSample``s.
    ref_inputs: (R, 3, H, W) the references that are not copies of their key frame (the
        padding at the start of a video or for still images), each image once;
    ref_samples: their R samples; ref_index[s][b]: the row of ``ref_inputs`` that is clip
        b's s-th reference, or None where it is its key frame itself.
    """
    key_inputs: Tensor
    key_samples: List[DetDataSample]
    ref_inputs: Tensor
    ref_samples: List[DetDataSample]
    ref_index: List[List[Optional[int]]]


class BaseVideoDetector(BaseModel):
    """Args:
        detector (dict): any mmdet DETR-family or two-stage detector config, or
            ``dict(config=PATH, **overrides)`` to take it from a config file (see
            ``resolve_detector_cfg``).
        num_ref_frames (int): past frames a key frame reads (memory capacity at test).
        frozen_detector (bool): freeze the base detector's weights, as video finetuning on
            top of a trained single-frame detector does. Frozen parts also stay in eval mode
            while training (no dropout, fixed BN statistics), so they compute in training
            exactly what they compute at test.
        unfrozen_detector_modules (Sequence[str], optional): detector submodules left
            trainable (and in train mode) when frozen; None means the method's default
            (``default_unfrozen_modules``), ``[]`` freezes everything. Only meaningful with
            ``frozen_detector=True``.
        stage_order (str): the sampling function S at test time: 'descending' | 'ascending'
            | 'random'; the training pipeline's ``PastRefFrameSample(order=...)`` must be the
            same (``DynamicStopHook`` checks it when training starts).
        adapter (dict, optional): options of the family adapter, e.g. ``num_objects`` (how
            many RPN proposals of a two-stage detector become objects).
        data_preprocessor (dict, optional): defaults to ``track_preprocessor_cfg(detector)``.
        rescoring (dict, optional): a post-processing module (MODELS registry, e.g.
            ``dict(type='OnlineBoxRescoring')``) called on every frame's detections,
            ``rescoring(results, new_video)``; it keeps its own per-video state, which
            ``new_video`` (the memory has just been reset) tells it to drop.
    """

    def __init__(self,
                 detector: dict,
                 num_ref_frames: int,
                 frozen_detector: bool = True,
                 unfrozen_detector_modules: Optional[Sequence[str]] = None,
                 stage_order: str = 'descending',
                 adapter: Optional[dict] = None,
                 data_preprocessor: Optional[dict] = None,
                 init_cfg=None,
                 rescoring: Optional[dict] = None):
        if stage_order not in STAGE_ORDERS:
            raise ValueError(f'stage_order must be one of {STAGE_ORDERS}, got {stage_order!r}')
        if not frozen_detector and unfrozen_detector_modules is not None:
            raise ValueError(f'unfrozen_detector_modules={list(unfrozen_detector_modules)} '
                             f'has no effect with frozen_detector=False (the whole detector '
                             f'trains): drop it or set frozen_detector=True')
        detector = resolve_detector_cfg(detector)  # ConfigDict: mmdet reads train_cfg.rpn
        if data_preprocessor is None:
            data_preprocessor = track_preprocessor_cfg(detector)
        detector.pop('data_preprocessor', None)  # frames arrive preprocessed by the wrapper
        super().__init__(data_preprocessor=data_preprocessor, init_cfg=init_cfg)
        self.detector = MODELS.build(detector)
        self.adapter = build_adapter(self.detector, **(adapter or {}))
        self.num_ref_frames = num_ref_frames
        self.stage_order = stage_order
        self.memory = FrameMemory(num_ref_frames)
        self.rescoring = MODELS.build(rescoring) if rescoring else None

        self.frozen_detector = frozen_detector
        self.unfrozen_modules: Tuple[str, ...] = ()
        if frozen_detector:
            self.unfrozen_modules = tuple(self.default_unfrozen_modules()
                                          if unfrozen_detector_modules is None
                                          else unfrozen_detector_modules)
            trainable = set(unfrozen_parameter_names(self.detector, self.unfrozen_modules))
            for name, param in self.detector.named_parameters():
                param.requires_grad_(name in trainable)
        self.trains_detector = not frozen_detector or any(
            p.requires_grad for p in self.detector.parameters())

    def default_unfrozen_modules(self) -> Sequence[str]:
        """Detector modules that train when the detector is frozen and none are named: its
        classification heads (SSGA's paper recipe)."""
        return self.adapter.classifier_modules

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
        """Frozen parts of the detector stay in eval mode. A module is frozen when none of
        its parameters train and it lies outside every unfrozen module; the detector object
        itself keeps ``mode`` while any of it trains, since some detectors branch on their
        own ``training`` flag to compute their loss (DINO's denoising queries)."""
        super().train(mode)
        if not mode or not self.frozen_detector:
            return self
        unfrozen = tuple(m + '.' for m in self.unfrozen_modules)
        for name, module in self.detector.named_modules():
            inside = name and (name + '.').startswith(unfrozen)
            if not inside and not any(p.requires_grad for p in module.parameters()):
                module.training = False  # not .eval(): its unfrozen children keep training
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
    @abstractmethod
    def loss(self, inputs: Tensor, data_samples: List[TrackDataSample]) -> Dict[str, Tensor]:
        """The method's losses on a batch of training clips."""

    def split_clip(self, inputs: Tensor, data_samples: List[TrackDataSample]) -> TrainingClip:
        """Key frame and references of each training clip (``PastRefFrameSample`` +
        ``PackTrackInputs``); a reference that is a copy of its key frame is not repeated."""
        key_idx = [self._key_index(track) for track in data_samples]
        ref_idx = [list(track.metainfo.get('ref_frames_inds', [])) for track in data_samples]
        counts = {len(r) for r in ref_idx}
        if counts != {self.num_ref_frames}:
            raise ValueError(
                f'each sample needs {self.num_ref_frames} reference frames '
                f'(PastRefFrameSample(num_ref_frames=...)), got {sorted(counts)}')
        key_samples = [track[k] for track, k in zip(data_samples, key_idx)]
        key_inputs = inputs[torch.arange(len(data_samples)), torch.tensor(key_idx)]
        rows, ref_index = [], [[None] * len(data_samples) for _ in range(self.num_ref_frames)]
        for b, refs in enumerate(ref_idx):
            for s, r in enumerate(refs):
                if data_samples[b][r].img_id != key_samples[b].img_id:
                    ref_index[s][b] = len(rows)
                    rows.append((b, r))
        ref_inputs = (inputs[torch.tensor([b for b, _ in rows]), torch.tensor([r for _, r in rows])]
                      if rows else inputs.new_zeros(0, *inputs.shape[2:]))
        return TrainingClip(key_inputs, key_samples, ref_inputs,
                            [data_samples[b][r] for b, r in rows], ref_index)

    @staticmethod
    def _key_index(track: TrackDataSample) -> int:
        keys = track.metainfo.get('key_frames_inds')
        if not keys or len(keys) != 1:
            raise ValueError(f'a training sample needs exactly one key frame (key_frame_flags '
                             f'from PastRefFrameSample), got key_frames_inds={keys}')
        return keys[0]

    def _forward(self, inputs: Tensor, data_samples: List[TrackDataSample]):
        raise NotImplementedError(f'{type(self).__name__} has no tensor mode')

    # ---------------------------------------------------------------- inference
    def predict(self, inputs: Tensor, data_samples: List[TrackDataSample],
                rescale: bool = True) -> List[TrackDataSample]:
        """Online detection of the frames of one video, in the order given.

        inputs (1, T, 3, H, W): T = 1 in the usual frame-by-frame test loop; T > 1 detects a
        clip causally, exactly as T calls with one frame each would. Each frame's
        ``pred_instances`` (bboxes, scores, labels) is set on its ``DetDataSample``, with
        what the method reports per frame in its metainfo (SSGA: ``stages_used``).
        """
        if len(data_samples) != 1:
            raise ValueError(f'online inference takes one video per batch, got a batch of '
                             f'{len(data_samples)}: set the test dataloader batch_size=1')
        track = data_samples[0]
        for t in range(len(track)):
            track[t].pred_instances = self.predict_frame(inputs[0, t:t + 1], track[t], rescale)
        return data_samples

    def predict_frame(self, image: Tensor, data_sample: DetDataSample,
                      rescale: bool = True) -> InstanceData:
        """Detect one preprocessed frame (1, 3, H, W) and remember it for the next ones."""
        meta = data_sample.metainfo
        where = meta.get('img_path', 'frame')
        if meta.get('frame_id') is None:
            raise ValueError(f'{where}: no frame_id; online inference needs video_id and '
                             f'frame_id for every frame')
        shape = meta.get('img_shape', image.shape[-2:])
        if image.numel() == 0 or min(shape) == 0:
            raise ValueError(f'{where}: empty image (size {tuple(shape)}); a frame needs at '
                             f'least one pixel')
        video_id, frame_id = meta.get('video_id'), int(meta['frame_id'])
        self.memory.start_frame(video_id, frame_id)
        new_video = self.memory.last_frame_id is None  # reset: boundary or memory.reset()
        results, entry, info = self.detect_frame(image, data_sample, frame_id, rescale)
        dropped = self.memory.push(entry, frame_id)
        if dropped is not None:
            self.recycle(dropped)
        if self.rescoring is not None:
            results = self.rescoring(results, new_video)
        if info:
            data_sample.set_metainfo(info)
        return results

    def recycle(self, entry: object) -> None:
        """``entry``, what a past frame left, has just left the memory and no frame reads it
        again: a method may reuse its buffers for the next frame's entry (SSGA does)."""

    @abstractmethod
    def detect_frame(self, image: Tensor, data_sample: DetDataSample, frame_id: int,
                     rescale: bool) -> Tuple[InstanceData, object, dict]:
        """Detect the current frame with the memory's past frames. Returns its detections,
        what it leaves in the memory for the next frames, and what to report per frame (set
        on the sample's metainfo, e.g. ``stages_used``)."""
