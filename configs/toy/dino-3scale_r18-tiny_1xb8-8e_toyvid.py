# DINO (3 scales) sized for ToyVID on CPU: mmdet's DINO recipe (Deformable DETR with box
# refinement and two-stage proposals, plus denoising queries and mixed query selection, focal
# loss) shrunk to train from scratch on 2 cores in minutes. ResNet-18 at half width gives
# strides 8/16/32 (16x16, 8x8 and 4x4 cells at 128 px, enough for the 15-100 px ToyVID
# objects; a stride-4 level would quadruple the encoder's tokens); 1 encoder + 2 decoder
# layers with 4 sampling points per level, 128-d (SlimDINO: mmdet's DINO whose decoder's
# reference-point MLP is sized for any width; mmdet 3.3 builds DINO at 256-d only); 50 queries
# (a frame holds a handful of objects) and as many denoising queries. The short warm-up and the larger
# learning rate than DINO's 1e-4 suit small data.
# The backbone starts from the toy Faster R-CNN's, trained on the same ToyVID (its
# `backbone.` weights; the README's main job leaves that checkpoint at `backbone_checkpoint`,
# the study passes each dataset's own): DETRs learn slowly from scratch, which is why the
# paper's start from an ImageNet backbone, and this is the ToyVID counterpart of that.
# A plain mmdet config (no SSGA): the single-frame base detector.
_base_ = ['mmdet::_base_/default_runtime.py', '../_base_/datasets/toy_vid_frames.py']
custom_imports = dict(imports=['ssga_mmdet'], allow_failed_imports=False)

num_classes = 4
embed_dims = 128
num_levels = 3
backbone_checkpoint = 'work_dirs/toy_demo/base/epoch_4.pth'
ffn = dict(embed_dims=embed_dims, feedforward_channels=512, ffn_drop=0.0)
model = dict(
    type='SlimDINO',
    num_queries=50,
    with_box_refine=True,
    as_two_stage=True,
    num_feature_levels=num_levels,
    data_preprocessor=dict(
        type='DetDataPreprocessor',
        mean=[123.675, 116.28, 103.53],
        std=[58.395, 57.12, 57.375],
        bgr_to_rgb=True,
        pad_size_divisor=1),
    backbone=dict(
        type='ResNet', depth=18, base_channels=32, num_stages=4, out_indices=(1, 2, 3),
        frozen_stages=-1, norm_cfg=dict(type='BN', requires_grad=True), norm_eval=False,
        style='pytorch',
        init_cfg=dict(type='Pretrained', checkpoint=backbone_checkpoint, prefix='backbone.')),
    neck=dict(
        type='ChannelMapper', in_channels=[64, 128, 256], kernel_size=1,
        out_channels=embed_dims, act_cfg=None, norm_cfg=dict(type='GN', num_groups=32),
        num_outs=num_levels),
    encoder=dict(
        num_layers=1,
        layer_cfg=dict(
            self_attn_cfg=dict(embed_dims=embed_dims, num_levels=num_levels, num_points=4,
                               dropout=0.0),
            ffn_cfg=ffn)),
    decoder=dict(
        num_layers=2,
        return_intermediate=True,
        layer_cfg=dict(
            self_attn_cfg=dict(embed_dims=embed_dims, num_heads=8, dropout=0.0),
            cross_attn_cfg=dict(embed_dims=embed_dims, num_levels=num_levels, num_points=4,
                                dropout=0.0),
            ffn_cfg=ffn),
        post_norm_cfg=None),
    positional_encoding=dict(num_feats=embed_dims // 2, normalize=True, offset=0.0,
                             temperature=20),
    bbox_head=dict(
        type='DINOHead',
        num_classes=num_classes,
        embed_dims=embed_dims,
        sync_cls_avg_factor=True,
        loss_cls=dict(type='FocalLoss', use_sigmoid=True, gamma=2.0, alpha=0.25,
                      loss_weight=1.0),
        loss_bbox=dict(type='L1Loss', loss_weight=5.0),
        loss_iou=dict(type='GIoULoss', loss_weight=2.0)),
    dn_cfg=dict(
        label_noise_scale=0.5,
        box_noise_scale=1.0,
        group_cfg=dict(dynamic=True, num_groups=None, num_dn_queries=50)),
    train_cfg=dict(
        assigner=dict(
            type='HungarianAssigner',
            match_costs=[
                dict(type='FocalLossCost', weight=2.0),
                dict(type='BBoxL1Cost', weight=5.0, box_format='xywh'),
                dict(type='IoUCost', iou_mode='giou', weight=2.0)
            ])),
    test_cfg=dict(max_per_img=50))

# 8 epochs of the default ToyVID (1920 frames, 240 iterations each), the rate cut for the last:
# DETRs learn slowly, and after 4 this base had half the toy Faster R-CNN's AP50, too weak a
# base to tell what SSGA adds to a DETR (the study note has both).
max_epochs = 8
train_cfg = dict(type='EpochBasedTrainLoop', max_epochs=max_epochs, val_interval=max_epochs)
val_cfg = dict(type='ValLoop')
test_cfg = dict(type='TestLoop')
param_scheduler = [
    dict(type='LinearLR', start_factor=0.01, by_epoch=False, begin=0, end=100),
    dict(type='MultiStepLR', by_epoch=True, milestones=[max_epochs - 1], gamma=0.1)
]
optim_wrapper = dict(
    type='OptimWrapper',
    optimizer=dict(type='AdamW', lr=5e-4, weight_decay=1e-4),
    clip_grad=dict(max_norm=0.1, norm_type=2))
default_hooks = dict(
    logger=dict(interval=20),
    checkpoint=dict(interval=max_epochs, max_keep_ckpts=1))
auto_scale_lr = dict(enable=False, base_batch_size=8)
randomness = dict(seed=0)
