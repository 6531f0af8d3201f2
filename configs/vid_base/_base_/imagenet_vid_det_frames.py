# ImageNet VID + DET frames as plain images (mmdet's CocoDataset, no video logic) for step 1
# of the two-step recipe (docs/two_step_recipe.md): the single-frame base detector.
#
# Train: the VID training frames of FGFA's 15-frames-per-video protocol plus the DET images
# of the 30 classes, mixed with ConcatDataset. CocoDataset has no notion of the json's
# `is_vid_train_frame`, so it reads a frames-only file, imagenet_vid_train_15frames.json:
# imagenet_vid_train.json cut to its training frames (how to write it: the docs page). It
# is also 20x smaller, which matters for a dataset that loads every image's annotations.
# Val: every frame of the VID val videos, scored with VIDMetric like the video model, so the
# base and +SSGA rows compare. Augmentation (the paper's): random horizontal flip, short
# side 600 with the long side at most 1000.
#
# The names carry a vid_det_ prefix because a step-1 config inherits this file next to an
# mmdet detector config that already defines train_dataloader & co. (mmengine forbids a key
# in two bases); the config then takes them as
#   train_dataloader = dict(dataset={{_base_.vid_det_train_dataset}})
# (each carries _delete_=True, so it replaces the COCO dataset instead of merging into it).
vid_det_data_root = 'data/ILSVRC/'
vid_det_metainfo = dict(classes=(
    'airplane', 'antelope', 'bear', 'bicycle', 'bird', 'bus', 'car', 'cattle', 'dog',
    'domestic_cat', 'elephant', 'fox', 'giant_panda', 'hamster', 'horse', 'lion', 'lizard',
    'monkey', 'motorcycle', 'rabbit', 'red_panda', 'sheep', 'snake', 'squirrel', 'tiger',
    'train', 'turtle', 'watercraft', 'whale', 'zebra'))
vid_det_img_scale = (1000, 600)  # (long, short): short side 600, long side at most 1000

vid_det_train_pipeline = [
    dict(type='LoadImageFromFile'),
    dict(type='LoadAnnotations', with_bbox=True),
    dict(type='Resize', scale=vid_det_img_scale, keep_ratio=True),
    dict(type='RandomFlip', prob=0.5),
    dict(type='PackDetInputs')
]
vid_det_test_pipeline = [
    dict(type='LoadImageFromFile'),
    dict(type='Resize', scale=vid_det_img_scale, keep_ratio=True),
    dict(type='LoadAnnotations', with_bbox=True),
    dict(type='PackDetInputs',
         meta_keys=('img_id', 'img_path', 'ori_shape', 'img_shape', 'scale_factor'))
]
vid_det_train_dataset = dict(
    _delete_=True,
    type='ConcatDataset',
    datasets=[
        dict(type='CocoDataset', data_root=vid_det_data_root, metainfo=vid_det_metainfo,
             ann_file='annotations/imagenet_vid_train_15frames.json',
             data_prefix=dict(img='Data/VID/'), filter_cfg=dict(filter_empty_gt=True),
             pipeline=vid_det_train_pipeline),
        dict(type='CocoDataset', data_root=vid_det_data_root, metainfo=vid_det_metainfo,
             ann_file='annotations/imagenet_det_30cls.json',
             data_prefix=dict(img='Data/DET/'), filter_cfg=dict(filter_empty_gt=True),
             pipeline=vid_det_train_pipeline),
    ])
vid_det_val_dataset = dict(
    _delete_=True,
    type='CocoDataset', data_root=vid_det_data_root, metainfo=vid_det_metainfo,
    ann_file='annotations/imagenet_vid_val.json', data_prefix=dict(img='Data/VID/'),
    test_mode=True, pipeline=vid_det_test_pipeline)
vid_det_evaluator = dict(
    _delete_=True,
    type='VIDMetric', ann_file=vid_det_data_root + 'annotations/imagenet_vid_val.json')
