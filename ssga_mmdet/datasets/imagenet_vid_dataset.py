"""ImageNet VID (ILSVRC2015) with its 30 classes.

The paper's training set is VID + the DET images of the 30 classes; in a config that is
mmengine's ``ConcatDataset`` of two ``ImagenetVIDDataset`` (DET images have no
``video_id`` and become one-frame videos)::

    dict(type='ConcatDataset', datasets=[
        dict(type='ImagenetVIDDataset', ann_file='annotations/imagenet_vid_train.json',
             data_prefix=dict(img_path='Data/VID'), pipeline=train_pipeline),
        dict(type='ImagenetVIDDataset', ann_file='annotations/imagenet_det_30cls.json',
             data_prefix=dict(img_path='Data/DET'), pipeline=train_pipeline)])

The json files come from ``tools/dataset_converters/imagenet_vid_to_coco.py``.
"""
import colorsys

from mmdet.registry import DATASETS
from .coco_vid_dataset import CocoVIDDataset

# (WordNet id, class name) in the standard ImageNet VID order; label i is the i-th pair.
IMAGENET_VID_CLASSES = (
    ('n02691156', 'airplane'), ('n02419796', 'antelope'), ('n02131653', 'bear'),
    ('n02834778', 'bicycle'), ('n01503061', 'bird'), ('n02924116', 'bus'),
    ('n02958343', 'car'), ('n02402425', 'cattle'), ('n02084071', 'dog'),
    ('n02121808', 'domestic_cat'), ('n02503517', 'elephant'), ('n02118333', 'fox'),
    ('n02510455', 'giant_panda'), ('n02342885', 'hamster'), ('n02374451', 'horse'),
    ('n02129165', 'lion'), ('n01674464', 'lizard'), ('n02484322', 'monkey'),
    ('n03790512', 'motorcycle'), ('n02324045', 'rabbit'), ('n02509815', 'red_panda'),
    ('n02411705', 'sheep'), ('n01726692', 'snake'), ('n02355227', 'squirrel'),
    ('n02129604', 'tiger'), ('n04468005', 'train'), ('n01662784', 'turtle'),
    ('n04530566', 'watercraft'), ('n02062744', 'whale'), ('n02391049', 'zebra'))


def _spread_palette(n: int):
    # Hue steps of 7/n apart, so neighbouring labels get clearly different colours.
    return [tuple(int(255 * c) for c in colorsys.hsv_to_rgb((7 * i % n) / n, 0.8, 0.95))
            for i in range(n)]


@DATASETS.register_module()
class ImagenetVIDDataset(CocoVIDDataset):
    """``CocoVIDDataset`` with the 30 ImageNet VID classes (``metainfo``: ``classes``,
    ``wnids`` in the same order, ``palette``)."""

    METAINFO = dict(
        classes=tuple(name for _, name in IMAGENET_VID_CLASSES),
        wnids=tuple(wnid for wnid, _ in IMAGENET_VID_CLASSES),
        palette=_spread_palette(len(IMAGENET_VID_CLASSES)))
