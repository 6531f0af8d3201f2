"""SSGA-Net around any mmdet DETR-family or two-stage detector.

Training: a key frame and l past frames (``PastRefFrameSample`` + ``PackTrackInputs``); the
base detector runs once per distinct frame, the stages refine the key frame's objects with
the references in stage order, every stage is supervised with the base detector's own loss.
Inference: online, one frame at a time in video order; after a frame is detected,
``StepwiseGLAHead.remember`` decides what of it goes into ``self.memory`` for the next l
frames.
"""
import random
from typing import Dict, List, Optional, Tuple

import torch
from mmdet.registry import MODELS
from mmdet.structures import DetDataSample, TrackDataSample
from mmengine.structures import InstanceData
from torch import Tensor

from ..video.base_video_detector import BaseVideoDetector, TrainingClip
from ..video.frame_objects import FrameObjects, NeighbourFrame


@MODELS.register_module()
class SSGAVideoDetector(BaseVideoDetector):
    """Args:
        detector (dict): any mmdet DETR-family or two-stage detector config, or
            ``dict(config=PATH, **overrides)`` to take it from a config file.
        ssga_head (dict): a ``StepwiseGLAHead`` config; ``embed_dims`` and
            ``cls_out_channels`` default to the detector's. Its ``test_cfg`` (``delta``,
            ``max_stages``, ``stop_on``, ``scores``) is the one home of the test-time settings.
        **kwargs: ``BaseVideoDetector``'s (frozen_detector, unfrozen_detector_modules,
            stage_order, adapter, data_preprocessor, init_cfg, rescoring); the frozen
            detector's classification heads train unless ``unfrozen_detector_modules``
            says otherwise (the paper's recipe). One past frame per stage: the memory holds
            ``num_stages`` frames.
    """

    def __init__(self, detector: dict, ssga_head: dict, **kwargs):
        super().__init__(detector, ssga_head.get('num_stages', 4), **kwargs)
        head = dict(ssga_head)
        head.setdefault('type', 'StepwiseGLAHead')
        head.setdefault('embed_dims', self.adapter.embed_dims)
        head.setdefault('cls_out_channels', self.adapter.cls_out_channels)
        self.ssga_head = MODELS.build(head)
        if self.ssga_head.local_features == 'base_head' and not self.adapter.embeds_rois:
            raise ValueError(f'ssga_head.local_features=\'base_head\' embeds the neighbour RoIs '
                             f'with the base detector\'s box head; '
                             f'{type(self.detector).__name__} has none (use \'roi_conv\' or '
                             f'\'neighbour_embeds\')')
        thrs = getattr(self.adapter, 'stage_iou_thrs', ())
        if thrs and len(thrs) != self.ssga_head.num_stages:
            raise ValueError(f'adapter.stage_iou_thrs {thrs} names {len(thrs)} stages, the head '
                             f'has {self.ssga_head.num_stages}: one threshold per stage')

    # ---------------------------------------------------------------- training
    def loss(self, inputs: Tensor, data_samples: List[TrackDataSample]) -> Dict[str, Tensor]:
        clip = self.split_clip(inputs, data_samples)
        frame, base_losses = self._key_frame(clip, with_loss=self.trains_detector)
        losses = {f'base.{k}': v for k, v in (base_losses or {}).items()}
        neighbours = self._reference_neighbours(clip, frame)
        for i, out in enumerate(self.ssga_head(frame, neighbours, self.adapter)):
            stage_losses = self.adapter.stage_loss(out, frame, clip.key_samples, i)
            losses.update({f's{i + 1}.{k}': v for k, v in stage_losses.items()})
        return losses

    def _forward(self, inputs: Tensor, data_samples: List[TrackDataSample]) -> Tuple[dict, ...]:
        """Every stage's raw outputs for the key frames (no post-processing, no memory)."""
        clip = self.split_clip(inputs, data_samples)
        frame, _ = self._key_frame(clip)
        return tuple(self.ssga_head(frame, self._reference_neighbours(clip, frame),
                                    self.adapter))

    def _key_frame(self, clip: TrainingClip, with_loss: bool = False):
        """The base detector on the key frames: their ``FrameObjects`` (batch N) and, with
        ``with_loss``, its own losses; gradients only where some of it trains."""
        with torch.set_grad_enabled(torch.is_grad_enabled() and self.trains_detector):
            return self.adapter.frame_objects(self.adapter.extract_feat(clip.key_inputs),
                                              clip.key_samples, with_loss=with_loss)

    def _reference_neighbours(self, clip: TrainingClip,
                              frame: FrameObjects) -> List[NeighbourFrame]:
        """One ``NeighbourFrame`` (batch N) per stage: each reference image's backbone runs
        once, without gradient (the stages read it as the test memory would); a reference
        that is its key frame's copy reads the key frame itself."""
        head = self.ssga_head
        key = head.remember(frame.feats, frame, self.adapter)
        refs = None
        if len(clip.ref_samples):
            with torch.no_grad():
                feats = self.adapter.extract_feat(clip.ref_inputs)
                objects = (self.adapter.frame_objects(feats, clip.ref_samples)[0]
                           if head.reads_neighbour_boxes else None)
            refs = head.remember(feats, objects, self.adapter)
        neighbours = []
        for rows in clip.ref_index:
            picks = [(refs, r) if r is not None else (key, b) for b, r in enumerate(rows)]
            feats = tuple(torch.stack([src.feats[lv][i] for src, i in picks])
                          for lv in range(len(key.feats)))
            boxes = [src.boxes_xyxy[i] for src, i in picks]
            embeds = (None if key.embeds is None else
                      _stack_padded([src.embeds[i] for src, i in picks]))
            scores = (None if key.scores is None else
                      _stack_padded([src.scores[i][:, None] for src, i in picks])[..., 0])
            neighbours.append(NeighbourFrame(feats, _stack_padded(boxes), embeds,
                                             scores=scores))
        return neighbours

    # ---------------------------------------------------------------- inference
    _recycled: Optional[NeighbourFrame] = None  # the entry the memory dropped last

    def recycle(self, entry: NeighbourFrame) -> None:
        """The next frame's ``remember`` writes its pixel table over this dropped entry's."""
        self._recycled = entry

    def detect_frame(self, image: Tensor, data_sample: DetDataSample, frame_id: int,
                     rescale: bool) -> Tuple[InstanceData, NeighbourFrame, dict]:
        frame, current, outputs = self.refine_frame(image, data_sample, frame_id,
                                                    self.ssga_head.delta)
        final = outputs[-1] if outputs else dict(boxes=frame.boxes, deltas=None)
        logits = self.ssga_head.final_logits(frame, outputs)
        results = self.adapter.predict(logits, final['boxes'], final['deltas'], frame,
                                       [data_sample], rescale)[0]
        return results, current, dict(stages_used=len(outputs))

    def refine_frame(self, image: Tensor, data_sample: DetDataSample, frame_id: int,
                     delta: Optional[float]) -> Tuple[FrameObjects, NeighbourFrame, List[dict]]:
        """The frame's base objects, what it leaves in the memory, and the outputs of the
        stages it runs against the memory's past frames (every stage with ``delta`` None);
        the memory itself is left as it is (``predict_frame`` pushes the frame)."""
        head = self.ssga_head
        frame, _ = self.adapter.frame_objects(self.adapter.extract_feat(image), [data_sample])
        # SSGA's own part of a test frame, a few hundred small ops whose CPU time is mostly
        # per-op bookkeeping, runs under inference_mode: no version counters, no view
        # tracking. What it makes (the memory entry, the stages' outputs) is then read
        # outside it, never written in place; the base detector above runs as the caller
        # runs it (mmengine's test loop: no_grad), as the plain detector does.
        recycled, self._recycled = self._recycled, None  # written over at most once
        with torch.inference_mode(not torch.is_grad_enabled()):
            current = head.remember(frame.feats, frame, self.adapter, frame_id, recycled)
            rng = (random.Random(f'{data_sample.metainfo.get("video_id")}/{frame_id}')
                   if self.stage_order == 'random' else None)
            neighbours = self.memory.neighbours(current, frame_id, head.test_stages,
                                                self.stage_order, rng)
            return frame, current, head(frame, neighbours, self.adapter, delta=delta)


def _stack_padded(rows: List[Tensor]) -> Tensor:
    """Stack (M_b, F) sets of a neighbour's boxes or embeddings into (B, max M_b, F),
    repeating each set's last row (boxes are only read for their best IoU, and a repeated
    box brings its repeated embedding: a padded set changes nothing)."""
    m = max(len(r) for r in rows)
    if all(len(r) == m for r in rows):
        return torch.stack(rows)
    return torch.stack([torch.cat([r, r[-1:].expand(m - len(r), -1)]) if len(r) else
                        r.new_zeros(m, r.shape[-1]) for r in rows])
