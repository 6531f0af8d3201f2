"""What the head exchanges with the base detector and the memory, per frame."""
from dataclasses import dataclass, field
from typing import Optional, Tuple

import torch
import torch.nn.functional as F
from torch import Tensor


@dataclass
class FrameObjects:
    """A batch of B frames as the base detector sees them: the paper's F, dE_0, B_0, C_0.

    feats: the feature levels the head samples RoIs from, each (B, C, h, w).
    embeds: (B, N, D) object embeddings dE_0 (last decoder layer / shared-FC RoI feature).
    boxes: (B, N, 4) boxes B_0 in the adapter's own parametrisation (normalised cxcywh for
        DETR-family, absolute xyxy for R-CNN).
    boxes_xyxy: (B, N, 4) the same boxes in absolute input-image pixels, x1y1x2y2.
    logits: (B, N, K) class logits C_0 in the base head's convention.
    scores: (B, N) confidence of each object (its best foreground class probability).
    state: the adapter's own per-frame tensors (e.g. R-CNN's proposals), opaque to the rest.
    """
    feats: Tuple[Tensor, ...]
    embeds: Tensor
    boxes: Tensor
    boxes_xyxy: Tensor
    logits: Tensor
    scores: Tensor
    state: dict = field(default_factory=dict)


@dataclass
class NeighbourFrame:
    """A past frame as a stage needs it: its features and its own base detections.

    feats: levels as in FrameObjects.feats, each (B, C, h, w); none when the stages read no
        RoI in it (``local_features='neighbour_embeds'``).
    boxes_xyxy: (B, M, 4) its base boxes B_0 in input pixels (for ``roi_source='matched'``).
    embeds: (B, M, D) the base's embeddings of those boxes (``'neighbour_embeds'`` only).
    frame_id: its frame index in the video (-1 when unknown, e.g. a training reference).
    scores: (B, M) the base's confidence in each of those boxes (``confident_matches_only``).
    """
    feats: Tuple[Tensor, ...]
    boxes_xyxy: Tensor
    embeds: Optional[Tensor] = None
    frame_id: int = -1
    scores: Optional[Tensor] = None


def take_rows(values: Tensor, index: Tensor) -> Tensor:
    """(B, K, F): the rows ``index`` (B, K) of each image's (B, N, F) ``values``.

    One ``index_select`` of whole rows of the flattened (B*N, F) values: ``torch.gather``
    with the index expanded over F computes an offset per value, several times slower on the
    CPU."""
    b, n, f = values.shape
    if b > 1:
        index = index + torch.arange(b, device=index.device)[:, None] * n
    return values.reshape(b * n, f).index_select(0, index.flatten()).view(b, -1, f)


def batched_rois(boxes: Tensor) -> Tensor:
    """(B*N, 5) rois, batch index first, of each image's (B, N, 4) boxes: mmdet's ``bbox2roi``
    for images with equally many boxes, without its per-image list."""
    b, n, _ = boxes.shape
    if b == 1:  # online inference: batch index 0 everywhere, one op instead of five
        return F.pad(boxes.reshape(n, 4), (1, 0))
    batch_idx = torch.arange(b, device=boxes.device, dtype=boxes.dtype)
    return torch.cat([batch_idx.repeat_interleave(n)[:, None], boxes.reshape(-1, 4)], 1)
