# ToyVID frames as a plain image dataset, for training and scoring the single-frame base
# detector with mmdet itself (a COCO-VID json is a valid COCO json). Generate the data with
# `python tools/dataset_converters/make_toy_vid.py data/toy_vid`.
dataset_type = 'CocoDataset'
data_root = 'data/toy_vid/'
metainfo = dict(
    classes=('disc_stripes', 'disc_dots', 'square_stripes', 'square_checks'),
    palette=[(220, 20, 60), (0, 128, 255), (0, 160, 0), (255, 160, 0)])
backend_args = None
img_scale = (128, 128)  # make_toy_vid's --size; Resize also records scale_factor

train_pipeline = [
    dict(type='LoadImageFromFile', backend_args=backend_args),
    dict(type='LoadAnnotations', with_bbox=True),
    dict(type='Resize', scale=img_scale, keep_ratio=True),
    dict(type='RandomFlip', prob=0.5),
    # ToyVID's colours say nothing about the class (each object draws its own; the classes
    # differ in texture only): brightness, contrast, saturation and hue jitter is free of label
    # leakage and keeps a base from telling its 96 training videos' objects apart by colour.
    dict(type='PhotoMetricDistortion', hue_delta=90),
    dict(type='PackDetInputs')
]
test_pipeline = [
    dict(type='LoadImageFromFile', backend_args=backend_args),
    dict(type='LoadAnnotations', with_bbox=True),
    dict(type='Resize', scale=img_scale, keep_ratio=True),
    dict(type='PackDetInputs',
         meta_keys=('img_id', 'img_path', 'ori_shape', 'img_shape', 'scale_factor'))
]
train_dataloader = dict(
    batch_size=8,
    num_workers=2,
    persistent_workers=True,
    sampler=dict(type='DefaultSampler', shuffle=True),
    dataset=dict(
        type=dataset_type,
        data_root=data_root,
        metainfo=metainfo,
        ann_file='annotations/toy_vid_train.json',
        data_prefix=dict(img='Data/VID/'),
        filter_cfg=dict(filter_empty_gt=True),
        pipeline=train_pipeline,
        backend_args=backend_args))
val_dataloader = dict(
    batch_size=1,
    num_workers=2,
    persistent_workers=True,
    drop_last=False,
    sampler=dict(type='DefaultSampler', shuffle=False),
    dataset=dict(
        type=dataset_type,
        data_root=data_root,
        metainfo=metainfo,
        ann_file='annotations/toy_vid_val.json',
        data_prefix=dict(img='Data/VID/'),
        test_mode=True,
        pipeline=test_pipeline,
        backend_args=backend_args))
test_dataloader = val_dataloader
# The same metric as the video model's, so base and +SSGA rows are comparable.
val_evaluator = dict(type='VIDMetric', ann_file=data_root + 'annotations/toy_vid_val.json')
test_evaluator = val_evaluator
