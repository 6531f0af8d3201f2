# The single-frame base detector of the ToyVID demo: mmdet's Faster R-CNN, shrunk to train
# from scratch on 2 CPU cores in minutes (ResNet-18 at half width, 64-channel FPN, 256-d box
# head, anchors and proposal counts sized for 128 px frames). A plain mmdet config: no SSGA.
# tools/run_toy_demo.sh and the study train it with
# --cfg-options model.roi_head.bbox_roi_extractor.type=GatherRoIExtractor (the plugin's
# computation of this extractor: same features and gradients, training about 1.6x faster on
# the CPU); scored and timed as written here.
_base_ = [
    'mmdet::_base_/models/faster-rcnn_r50_fpn.py', 'mmdet::_base_/default_runtime.py',
    '../_base_/datasets/toy_vid_frames.py'
]
num_classes = 4
model = dict(
    backbone=dict(
        depth=18, base_channels=32, frozen_stages=-1,
        norm_cfg=dict(type='BN', requires_grad=True), norm_eval=False, init_cfg=None),
    neck=dict(in_channels=[32, 64, 128, 256], out_channels=64),
    rpn_head=dict(
        in_channels=64, feat_channels=64,
        anchor_generator=dict(scales=[4], strides=[4, 8, 16, 32, 64])),
    roi_head=dict(
        bbox_roi_extractor=dict(out_channels=64),
        bbox_head=dict(in_channels=64, fc_out_channels=256, num_classes=num_classes)),
    train_cfg=dict(
        rpn_proposal=dict(nms_pre=1000, max_per_img=300),
        rcnn=dict(sampler=dict(num=128))),
    test_cfg=dict(
        rpn=dict(nms_pre=300, max_per_img=100),
        rcnn=dict(max_per_img=50)))

# 4 epochs of the default ToyVID (1920 frames, 956 iterations), with the colour jitter of
# the dataset config: trained for 2 epochs without it, the base scored far lower on val than
# on train videos, and that gap decided whether SSGA's stages helped (the study report).
max_epochs = 4
train_cfg = dict(type='EpochBasedTrainLoop', max_epochs=max_epochs, val_interval=max_epochs)
val_cfg = dict(type='ValLoop')
test_cfg = dict(type='TestLoop')
param_scheduler = [
    dict(type='LinearLR', start_factor=0.01, by_epoch=False, begin=0, end=100),
    dict(type='MultiStepLR', by_epoch=False, milestones=[800], gamma=0.1)
]
optim_wrapper = dict(
    type='OptimWrapper',
    optimizer=dict(type='AdamW', lr=1e-3, weight_decay=1e-4),
    clip_grad=dict(max_norm=10.0))
default_hooks = dict(
    logger=dict(interval=20),
    checkpoint=dict(interval=max_epochs, max_keep_ckpts=1))
auto_scale_lr = dict(enable=False, base_batch_size=8)
randomness = dict(seed=0)
