"""Evaluation on video detection data: COCO-style, ImageNet VID-style (small-object rule),
motion-speed and degraded/clean box AP (``VIDMetric``)."""
from .motion_iou import SPEED_BINS, motion_ious, speed_bin
from .vid_ap import devkit_iou, small_object_iou_thr, vid_average_precisions
from .vid_metric import VIDMetric

__all__ = ['VIDMetric', 'SPEED_BINS', 'motion_ious', 'speed_bin', 'devkit_iou',
           'small_object_iou_thr', 'vid_average_precisions']
