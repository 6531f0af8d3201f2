"""Ground-truth motion IoU and the slow / medium / fast split of FGFA (Zhu et al., 2017).

A GT box's motion IoU is the mean IoU with the boxes of the same object (same ``video_id``
and ``instance_id``) in the frames within +-10 frame ids where the object is annotated, the
box's own frame excluded. It is computed here from the tracks in the COCO-VID json instead of
FGFA's ``vid_groundtruth_motion_iou.mat``. IoU uses the devkit's inclusive pixels, like
``vid_ap``.

Bins: slow > 0.9, medium 0.7 - 0.9 (both ends included), fast < 0.7. FGFA's ranges
([0, 0.7], [0.7, 0.9], [0.9, 1]) share their end points, so a box of exactly 0.7 or 0.9
counts in two bins there; here the bins partition the boxes.

A box with no annotated neighbour within the window (an object seen in one frame only, an
annotation without ``instance_id``, an image without ``video_id``/``frame_id``) has no motion
IoU and is binned as fast: FGFA loads an empty motion IoU as 0, so such boxes are fast in the
published numbers too, and an object without temporal context is the hard case the fast bin
stands for.
"""
import math
from collections import defaultdict
from typing import Dict, Sequence

import numpy as np

from .vid_ap import devkit_iou

WINDOW = 10  # frames on each side, as in FGFA
SPEED_BINS = ('slow', 'medium', 'fast')
SLOW_ABOVE = 0.9
FAST_BELOW = 0.7


def motion_ious(images: Sequence[dict], annotations: Sequence[dict]) -> Dict[int, float]:
    """Motion IoU of every annotation of a COCO-VID json.

    Args:
        images: the json's ``images`` (``id``, and ``video_id``, ``frame_id`` for video frames).
        annotations: the json's ``annotations`` (``id``, ``image_id``, ``bbox`` xywh, and
            ``instance_id`` for tracked objects).

    Returns:
        annotation id -> motion IoU, NaN where the box has no annotated neighbour.
    """
    frames = {img['id']: (img.get('video_id'), img.get('frame_id')) for img in images}
    tracks = defaultdict(list)  # (video_id, instance_id) -> [(frame_id, ann_id, xyxy)]
    result = {}
    for ann in annotations:
        video_id, frame_id = frames[ann['image_id']]
        if ann.get('instance_id') is None or video_id is None or frame_id is None:
            result[ann['id']] = math.nan
            continue
        x, y, w, h = ann['bbox']
        tracks[video_id, ann['instance_id']].append((frame_id, ann['id'], (x, y, x + w, y + h)))
    for track in tracks.values():
        frame_ids = np.array([t[0] for t in track])
        boxes = np.array([t[2] for t in track], dtype=np.float64)
        for i, (frame_id, ann_id, _) in enumerate(track):
            offset = np.abs(frame_ids - frame_id)
            neighbours = (offset <= WINDOW) & (offset > 0)
            result[ann_id] = float(devkit_iou(boxes[i:i + 1], boxes[neighbours]).mean()) \
                if neighbours.any() else math.nan
    return result


def speed_bin(motion_iou: float) -> str:
    """'slow' (> 0.9), 'medium' (0.7 - 0.9) or 'fast' (< 0.7, or no motion IoU)."""
    if math.isnan(motion_iou) or motion_iou < FAST_BELOW:
        return 'fast'
    return 'slow' if motion_iou > SLOW_ABOVE else 'medium'
