"""The contract between ``SSGAVideoDetector`` and one family of mmdet detectors.

An adapter reads a wrapped detector through its public (or documented-internal) methods so
the wrapper and the head never branch on the detector type. It holds a plain reference to the
detector (not a submodule: the detector's parameters are registered once, by the wrapper).
"""
from abc import ABCMeta, abstractmethod
from typing import Dict, List, Optional, Sequence, Tuple

import torch
from mmdet.structures import DetDataSample
from mmengine.structures import InstanceData
from torch import Tensor, nn

from ..frame_objects import FrameObjects, take_rows


class DetectorAdapter(metaclass=ABCMeta):
    """Args:
        detector: the wrapped mmdet detector.
    Attributes set by subclasses:
        embed_dims (int): D of the object embeddings.
        cls_out_channels (int): width of the base classifier output.
        classifier_modules (tuple[str]): names (relative to the detector) of the
            classification heads, the part the paper leaves trainable while finetuning.
    """
    embed_dims: int
    cls_out_channels: int
    classifier_modules: Tuple[str, ...]

    def __init__(self, detector: nn.Module):
        self.detector = detector

    def extract_feat(self, inputs: Tensor) -> Tuple[Tensor, ...]:
        """inputs (B, 3, H, W) -> the detector's feature levels (backbone + neck)."""
        return self.detector.extract_feat(inputs)

    @abstractmethod
    def frame_objects(self, feats: Tuple[Tensor, ...], data_samples: List[DetDataSample],
                      with_loss: bool = False) -> Tuple[FrameObjects, Optional[Dict]]:
        """Run the rest of the base detector on extracted features. Returns the frame's
        objects and, with ``with_loss``, the base detector's own losses for these frames."""

    @property
    @abstractmethod
    def base_classifier(self) -> nn.Linear:
        """The last classification layer, which each stage's classifier starts from."""

    # whether ``embed_rois`` exists: the base detector embeds RoI features with a box head
    embeds_rois = False

    def embed_rois(self, roi_feats: Tensor) -> Tensor:
        """(M, C, S, S) RoI features -> (M, D) object embeddings by the base detector's own
        box head, for families that have one (``StepwiseGLAHead(local_features='base_head')``)."""
        raise NotImplementedError(f'{type(self).__name__} has no box head that embeds RoIs')

    def memory_entry(self, frame: FrameObjects, keep: Optional[Tensor] = None,
                     embeds: bool = False, scores: bool = False
                     ) -> Tuple[Tensor, Optional[Tensor], Optional[Tensor]]:
        """What a frame leaves in the memory for the later frames' matching ('matched'
        RoIs, 'neighbour_embeds'), without gradient: (B, M, 4) input-pixel x1y1x2y2 boxes,
        B_0, one per object, or with ``keep`` (B, K) object indices those objects' only;
        with ``embeds`` the base's (B, M, D) embedding of each box, what
        ``local_features='neighbour_embeds'`` keeps (dE_0 itself where the embedding is what
        predicted B_0: a DETR query's decoder state); with ``scores`` the base's (B, M)
        confidence in each (``confident_matches_only``); None where not asked for."""
        if keep is None:
            return (frame.boxes_xyxy.detach(), frame.embeds.detach() if embeds else None,
                    frame.scores.detach() if scores else None)
        return (take_rows(frame.boxes_xyxy, keep).detach(),
                take_rows(frame.embeds, keep).detach() if embeds else None,
                torch.gather(frame.scores, 1, keep).detach() if scores else None)

    @abstractmethod
    def to_xyxy(self, boxes: Tensor, frame: FrameObjects) -> Tensor:
        """(B, N, 4) boxes in the adapter's parametrisation -> absolute input-pixel x1y1x2y2."""

    @abstractmethod
    def refine(self, boxes: Tensor, deltas: Tensor, alpha: float, frame: FrameObjects) -> Tensor:
        """B_i = N_box(dE_i) (+) alpha * B_{i-1}: apply (B, N, 4) deltas to (B, N, 4) boxes."""

    @abstractmethod
    def scores(self, logits: Tensor) -> Tensor:
        """(B, N, K) logits -> (B, N) best foreground probability."""

    @abstractmethod
    def class_probs(self, logits: Tensor) -> Tensor:
        """(B, N, K) logits -> (B, N, K) the class probabilities the base head predicts."""

    @abstractmethod
    def stage_loss(self, stage: dict, frame: FrameObjects,
                   data_samples: List[DetDataSample], index: int = 0) -> Dict[str, Tensor]:
        """One stage's loss, computed the way the base detector computes its own, from the
        head's output for that stage (``logits``, ``boxes`` B_i, ``deltas``, ``prev_boxes``
        B_{i-1})."""

    @abstractmethod
    def predict(self, logits: Tensor, boxes: Tensor, deltas: Optional[Tensor],
                frame: FrameObjects, data_samples: List[DetDataSample],
                rescale: bool = True) -> List[InstanceData]:
        """Final detections through the base head's own post-processing. ``deltas`` is None
        when no stage ran (the base prediction)."""


def unfrozen_parameter_names(detector: nn.Module, module_names: Sequence[str]) -> List[str]:
    """Names of the detector's parameters inside ``module_names``; an unknown name is an
    error rather than a silently frozen module."""
    modules = dict(detector.named_modules())
    missing = [m for m in module_names if m not in modules]
    if missing:
        raise KeyError(f'unfrozen_detector_modules {missing} are not modules of '
                       f'{type(detector).__name__}')
    return [f'{m}.{p}' if m else p for m in module_names
            for p, _ in modules[m].named_parameters()]
