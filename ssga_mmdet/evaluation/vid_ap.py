"""ImageNet VID's own detection protocol: VOC-style AP at IoU 0.5 with the small-object rule.

This follows the ILSVRC VID devkit (``eval_vid_detection.m``) and FGFA's Python port of it,
including FGFA's motion-speed protocol (``vid_eval_motion``):

* Boxes are integer pixel boxes with inclusive corners, so a box's width is
  ``x2 - x1 + 1`` in IoU and in the small-object threshold. The COCO-VID json stores
  ``[xmin, ymin, xmax - xmin, ymax - ymin]`` of the VID XML, so ``x + w`` is the XML's
  ``xmax`` again and the numbers equal the devkit's on the same detections.
* Per GT box the IoU needed for a hit is ``min(0.5, w * h / ((w + 10) * (h + 10)))``.
* Matching, per image: detections in descending score order; each one takes, among the GT
  boxes of its class that are not taken yet and whose IoU with it reaches *their own*
  threshold, the one with the highest IoU (the first such box on ties). Unlike PASCAL VOC, a
  detection whose best GT is already taken may still take another GT above threshold.
* Ignored GT (boxes of the other speed bins, ``iscrowd`` boxes) take part in matching like
  any GT; a detection that takes one is neither TP nor FP. A detection that takes no GT counts
  as FP with FGFA's weight: 1 if it overlaps a counted GT (any class) more than an ignored
  one, 0 if the reverse, and on a tie the fraction of ignored GT in its image (or, for an image
  without GT, the fraction of all GT boxes that are counted). Without ignored GT every
  unmatched detection is simply one FP.
* Detections of a class are ranked by score over the whole set (ties keep image order, then
  detection order) and AP is the VOC all-point interpolated area under the PR curve.
* The mean is over the classes that have at least one counted GT box; a class without GT
  has no recall, its AP is undefined (NaN here) and it is left out of the mean (its
  detections cannot change any other class's AP).

mmdet's ``tpfp_imagenet`` is not reused: it shifts every GT box by -1 px before the IoU,
which for small boxes moves IoU far from the devkit's. Nor is its ``average_precision``: it
accumulates in float32, and the leaderboard json keeps full precision.
"""
from dataclasses import dataclass
from typing import List, Sequence

import numpy as np
IOU_THR = 0.5
PIXEL_TOLERANCE = 10  # devkit's allowance that lowers the IoU needed for small boxes


def devkit_iou(boxes1: np.ndarray, boxes2: np.ndarray) -> np.ndarray:
    """IoU of inclusive-pixel boxes (width ``x2 - x1 + 1``), in float64.

    Args:
        boxes1: (N, 4) xyxy.
        boxes2: (M, 4) xyxy.

    Returns:
        (N, M) IoU.
    """
    boxes1 = np.asarray(boxes1, dtype=np.float64).reshape(-1, 4)
    boxes2 = np.asarray(boxes2, dtype=np.float64).reshape(-1, 4)
    area1 = (boxes1[:, 2] - boxes1[:, 0] + 1) * (boxes1[:, 3] - boxes1[:, 1] + 1)
    area2 = (boxes2[:, 2] - boxes2[:, 0] + 1) * (boxes2[:, 3] - boxes2[:, 1] + 1)
    lt = np.maximum(boxes1[:, None, :2], boxes2[None, :, :2])
    rb = np.minimum(boxes1[:, None, 2:], boxes2[None, :, 2:])
    wh = np.clip(rb - lt + 1, 0, None)
    inter = wh[..., 0] * wh[..., 1]
    union = area1[:, None] + area2[None, :] - inter
    return inter / np.maximum(union, np.finfo(np.float64).eps)


def small_object_iou_thr(gt_boxes: np.ndarray) -> np.ndarray:
    """Per-GT IoU needed for a hit: ``min(0.5, w*h / ((w+10)*(h+10)))``.

    Args:
        gt_boxes: (G, 4) xyxy, inclusive pixels.

    Returns:
        (G,) thresholds.
    """
    gt_boxes = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
    w = gt_boxes[:, 2] - gt_boxes[:, 0] + 1
    h = gt_boxes[:, 3] - gt_boxes[:, 1] + 1
    return np.minimum(IOU_THR, w * h / ((w + PIXEL_TOLERANCE) * (h + PIXEL_TOLERANCE)))


def match_image(det_boxes: np.ndarray, det_scores: np.ndarray, det_labels: np.ndarray,
                gt_boxes: np.ndarray, gt_labels: np.ndarray):
    """Devkit greedy matching in one image (see the module docstring).

    Args:
        det_boxes: (D, 4) xyxy. det_scores: (D,). det_labels: (D,) class indices.
        gt_boxes: (G, 4) xyxy. gt_labels: (G,) class indices.

    Returns:
        matched_gt: (D,) int64, index of the GT each detection took, -1 for none.
        ious: (D, G) IoU of every detection with every GT (all classes).
    """
    ious = devkit_iou(det_boxes, gt_boxes)
    num_dets, num_gts = ious.shape
    matched_gt = np.full(num_dets, -1, dtype=np.int64)
    if num_dets == 0 or num_gts == 0:
        return matched_gt, ious
    candidate = (ious >= small_object_iou_thr(gt_boxes)[None, :]) & (
        np.asarray(det_labels)[:, None] == np.asarray(gt_labels)[None, :])
    taken = np.zeros(num_gts, dtype=bool)
    order = np.argsort(-np.asarray(det_scores, dtype=np.float64), kind='stable')
    # Detections with no GT above threshold cannot take one whatever the order: skip them.
    for det in order[candidate[order].any(axis=1)]:
        free = np.flatnonzero(candidate[det] & ~taken)
        if free.size:
            best = free[np.argmax(ious[det, free])]
            matched_gt[det] = best
            taken[best] = True
    return matched_gt, ious


@dataclass
class ImageMatches:
    """What one image contributes to any evaluation view, after matching.

    GT boxes are split into groups (e.g. speed bins, and ``iscrowd`` boxes); a view counts some
    groups and ignores the others, so one matching serves every view.

    Attributes:
        scores: (D,) detection scores.
        labels: (D,) detection class indices.
        matched_group: (D,) group of the GT the detection took, -1 if it took none.
        group_max_iou: (D, K) highest IoU of the detection with a GT of each group
            (any class); -1 where the image has no GT of that group.
        gt_labels: (G,) class of each GT box. gt_groups: (G,) group of each GT box.
    """
    scores: np.ndarray
    labels: np.ndarray
    matched_group: np.ndarray
    group_max_iou: np.ndarray
    gt_labels: np.ndarray
    gt_groups: np.ndarray


def image_matches(det_boxes: np.ndarray, det_scores: np.ndarray, det_labels: np.ndarray,
                  gt_boxes: np.ndarray, gt_labels: np.ndarray, gt_groups: np.ndarray,
                  num_groups: int) -> ImageMatches:
    """Match one image and keep what the views need.

    Args:
        det_boxes: (D, 4) xyxy. det_scores: (D,). det_labels: (D,) class indices.
        gt_boxes: (G, 4) xyxy. gt_labels: (G,) class indices. gt_groups: (G,) in [0, K).
        num_groups: K.
    """
    det_labels = np.asarray(det_labels, dtype=np.int64).reshape(-1)
    gt_labels = np.asarray(gt_labels, dtype=np.int64).reshape(-1)
    gt_groups = np.asarray(gt_groups, dtype=np.int64).reshape(-1)
    matched_gt, ious = match_image(det_boxes, det_scores, det_labels, gt_boxes, gt_labels)
    matched_group = np.full_like(matched_gt, -1)
    hit = matched_gt >= 0
    matched_group[hit] = gt_groups[matched_gt[hit]]
    group_max_iou = np.full((len(det_labels), num_groups), -1.0)
    for group in range(num_groups):
        in_group = gt_groups == group
        if in_group.any():
            group_max_iou[:, group] = ious[:, in_group].max(axis=1, initial=-1.0)
    return ImageMatches(np.asarray(det_scores, dtype=np.float64).reshape(-1), det_labels,
                        matched_group, group_max_iou, gt_labels, gt_groups)


def view_tp_fp(matches: ImageMatches, counted: np.ndarray, empty_weight: float):
    """TP and (FGFA-weighted) FP of one image's detections in a view.

    Args:
        matches: the image's matching.
        counted: (K,) bool, groups whose GT count in this view; the rest are ignored.
        empty_weight: FP weight of an unmatched detection in an image without GT.

    Returns:
        tp: (D,) in {0, 1}. fp: (D,) in [0, 1].
    """
    matched = matches.matched_group >= 0
    tp = (matched & counted[np.maximum(matches.matched_group, 0)]).astype(np.float64)
    iou_counted = matches.group_max_iou[:, counted].max(axis=1, initial=-1.0)
    iou_ignored = matches.group_max_iou[:, ~counted].max(axis=1, initial=-1.0)
    num_gts = len(matches.gt_groups)
    tie_weight = (~counted[matches.gt_groups]).sum() / num_gts if num_gts else empty_weight
    fp = np.where(iou_counted > iou_ignored, 1.0,
                  np.where(iou_ignored > iou_counted, 0.0, tie_weight))
    fp[matched] = 0.0
    return tp, fp


def vid_average_precisions(images: Sequence[ImageMatches], counted: np.ndarray,
                           num_classes: int):
    """Per-class VID AP of a view over a set of images.

    Args:
        images: the matchings of the view's images, in a fixed order (ties in score keep it).
        counted: (K,) bool, groups whose GT count; the others are ignored.
        num_classes: C.

    Returns:
        ap: (C,) float64, NaN for classes without counted GT.
        num_pos: (C,) int64 counted GT boxes per class.
    """
    counted = np.asarray(counted, dtype=bool)
    gt_labels = _concat([m.gt_labels for m in images], np.int64)
    gt_counted = counted[_concat([m.gt_groups for m in images], np.int64)]
    num_pos = np.bincount(gt_labels[gt_counted], minlength=num_classes)
    empty_weight = gt_counted.mean() if gt_counted.size else 1.0
    tps, fps = zip(*(view_tp_fp(m, counted, empty_weight) for m in images)) if images \
        else ((), ())
    scores = _concat([m.scores for m in images], np.float64)
    labels = _concat([m.labels for m in images], np.int64)
    tp, fp = _concat(tps, np.float64), _concat(fps, np.float64)
    order = np.argsort(-scores, kind='stable')
    labels, tp, fp = labels[order], tp[order], fp[order]
    ap = np.full(num_classes, np.nan)
    for cls in np.flatnonzero(num_pos > 0):
        tp_cum = np.cumsum(tp[labels == cls])
        fp_cum = np.cumsum(fp[labels == cls])
        recall = tp_cum / num_pos[cls]
        precision = tp_cum / np.maximum(tp_cum + fp_cum, np.finfo(np.float64).eps)
        ap[cls] = voc_all_point_ap(recall, precision)
    return ap, num_pos


def voc_all_point_ap(recall: np.ndarray, precision: np.ndarray) -> float:
    """Area under the PR curve with precision made monotone (VOC 2010+ / devkit).

    Args:
        recall: (D,) non-decreasing. precision: (D,).
    """
    recall = np.concatenate(([0.0], recall, [1.0]))
    precision = np.concatenate(([0.0], precision, [0.0]))
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    steps = np.flatnonzero(recall[1:] != recall[:-1])
    return float(np.sum((recall[steps + 1] - recall[steps]) * precision[steps + 1]))


def mean_ap(ap: np.ndarray) -> float:
    """Mean over classes with GT (the NaN entries are the classes without)."""
    ap = np.asarray(ap, dtype=np.float64)
    return float(np.nanmean(ap)) if np.isfinite(ap).any() else float('nan')


def _concat(arrays: List[np.ndarray], dtype) -> np.ndarray:
    return np.concatenate(arrays).astype(dtype) if len(arrays) else np.zeros(0, dtype)
