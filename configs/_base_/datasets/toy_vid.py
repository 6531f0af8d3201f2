# ToyVID as video: a key frame and its past references for training, every frame in video
# order for testing. Generate the data with
# `python tools/dataset_converters/make_toy_vid.py data/toy_vid`.
dataset_type = 'CocoVIDDataset'
data_root = 'data/toy_vid/'
metainfo = dict(
    classes=('disc_stripes', 'disc_dots', 'square_stripes', 'square_checks'),
    palette=[(220, 20, 60), (0, 128, 255), (0, 160, 0), (255, 160, 0)])
backend_args = None
img_scale = (128, 128)  # make_toy_vid's --size; Resize also records scale_factor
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
             # the base detector's colour jitter (toy_vid_frames.py says why), one draw per
             # clip: a video keeps its colours, so key frame and references share it
             dict(type='PhotoMetricDistortion', hue_delta=90),
         ]),
    dict(type='PackTrackInputs', meta_keys=('degraded', 'degradation'))
]
test_pipeline = [
    dict(type='TransformBroadcaster',
         transforms=[
             dict(type='LoadImageFromFile', backend_args=backend_args),
             dict(type='LoadTrackAnnotations'),
             dict(type='Resize', scale=img_scale, keep_ratio=True),
         ]),
    dict(type='PackTrackInputs', meta_keys=('degraded', 'degradation'))
]
train_dataloader = dict(
    batch_size=4,
    num_workers=2,
    persistent_workers=True,
    sampler=dict(type='DefaultSampler', shuffle=True),
    dataset=dict(
        type=dataset_type,
        data_root=data_root,
        metainfo=metainfo,
        ann_file='annotations/toy_vid_train.json',
        data_prefix=dict(img_path='Data/VID/'),
        pipeline=train_pipeline,
        backend_args=backend_args))
val_dataloader = dict(
    batch_size=1,  # online: one frame of one video at a time
    num_workers=2,
    persistent_workers=True,
    sampler=dict(type='TrackImgSampler'),  # video order; a video stays on one rank
    dataset=dict(
        type=dataset_type,
        data_root=data_root,
        metainfo=metainfo,
        ann_file='annotations/toy_vid_val.json',
        data_prefix=dict(img_path='Data/VID/'),
        test_mode=True,
        pipeline=test_pipeline,
        backend_args=backend_args))
test_dataloader = val_dataloader
val_evaluator = dict(type='VIDMetric', ann_file=data_root + 'annotations/toy_vid_val.json')
test_evaluator = val_evaluator
