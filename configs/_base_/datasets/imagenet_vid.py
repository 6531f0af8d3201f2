# ImageNet VID + DET (the 30 VID classes) for video detectors, in the paper's setting: random
# flip, short side 600 and long side at most 1000; VID train frames by FGFA's 15-per-video
# protocol, DET images as one-frame videos (their references are copies of themselves).
# Convert ILSVRC2015 with tools/dataset_converters/imagenet_vid_to_coco.py.
dataset_type = 'ImagenetVIDDataset'
data_root = 'data/ILSVRC/'
backend_args = None
img_scale = (1000, 600)
num_ref_frames = 4  # = the SSGA head's num_stages
stage_order = 'descending'  # the sampling function S; the model's test memory uses the same

train_pipeline = [
    dict(type='PastRefFrameSample', num_ref_frames=num_ref_frames, frame_range=8,
         order=stage_order),
    dict(type='TransformBroadcaster',
         share_random_params=True,
         transforms=[
             dict(type='LoadImageFromFile', backend_args=backend_args),
             dict(type='LoadTrackAnnotations'),
             dict(type='Resize', scale=img_scale, keep_ratio=True),
             dict(type='RandomFlip', prob=0.5),
         ]),
    dict(type='PackTrackInputs')
]
test_pipeline = [
    dict(type='TransformBroadcaster',
         transforms=[
             dict(type='LoadImageFromFile', backend_args=backend_args),
             dict(type='LoadTrackAnnotations'),
             dict(type='Resize', scale=img_scale, keep_ratio=True),
         ]),
    dict(type='PackTrackInputs')
]
train_dataloader = dict(
    batch_size=1,
    num_workers=4,
    persistent_workers=True,
    sampler=dict(type='DefaultSampler', shuffle=True),
    dataset=dict(
        type='ConcatDataset',
        datasets=[
            dict(type=dataset_type, data_root=data_root,
                 ann_file='annotations/imagenet_vid_train.json',
                 data_prefix=dict(img_path='Data/VID/'), pipeline=train_pipeline,
                 backend_args=backend_args),
            dict(type=dataset_type, data_root=data_root,
                 ann_file='annotations/imagenet_det_30cls.json',
                 data_prefix=dict(img_path='Data/DET/'), pipeline=train_pipeline,
                 backend_args=backend_args),
        ]))
val_dataloader = dict(
    batch_size=1,  # online: one frame of one video at a time
    num_workers=2,
    persistent_workers=True,
    sampler=dict(type='TrackImgSampler'),  # video order; a video stays on one rank
    dataset=dict(
        type=dataset_type,
        data_root=data_root,
        ann_file='annotations/imagenet_vid_val.json',
        data_prefix=dict(img_path='Data/VID/'),
        test_mode=True,
        pipeline=test_pipeline,
        backend_args=backend_args))
test_dataloader = val_dataloader
val_evaluator = dict(type='VIDMetric', ann_file=data_root + 'annotations/imagenet_vid_val.json')
test_evaluator = val_evaluator
