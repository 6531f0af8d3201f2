# SMCA-DETR (single scale) sized for ToyVID on CPU: mmdet's DETR recipe shrunk to train from
# scratch on 2 cores (ResNet-18 at half width, its stride-16 map: at 128 px a stride-32 map is
# 4x4 cells, too coarse for a spatial prior to matter; 128-d transformer, 2 encoder + 2 decoder
# layers, 30 queries). A plain mmdet config (no SSGA): the single-frame base detector. The loss
# and matcher are DETR's own (softmax CE, bg weight 0.1), so the same config with type='DETR',
# bbox_head type='DETRHead' and no beta/init_scale is plain DETR, for a side-by-side comparison.
_base_ = ['mmdet::_base_/default_runtime.py', '../_base_/datasets/toy_vid_frames.py']
custom_imports = dict(imports=['ssga_mmdet'], allow_failed_imports=False)

num_classes = 4
embed_dims = 128
attn = dict(embed_dims=embed_dims, num_heads=8, dropout=0.0, batch_first=True)
ffn = dict(embed_dims=embed_dims, feedforward_channels=512, num_fcs=2, ffn_drop=0.0,
           act_cfg=dict(type='ReLU', inplace=True))
model = dict(
    type='SMCADETR',
    num_queries=30,
    data_preprocessor=dict(
        type='DetDataPreprocessor',
        mean=[123.675, 116.28, 103.53],
        std=[58.395, 57.12, 57.375],
        bgr_to_rgb=True,
        pad_size_divisor=1),
    backbone=dict(
        type='ResNet', depth=18, base_channels=32, num_stages=3, strides=(1, 2, 2),
        dilations=(1, 1, 1), out_indices=(2, ),
        frozen_stages=-1, norm_cfg=dict(type='BN', requires_grad=True), norm_eval=False,
        style='pytorch', init_cfg=None),
    neck=dict(
        type='ChannelMapper', in_channels=[128], kernel_size=1, out_channels=embed_dims,
        act_cfg=None, norm_cfg=None, num_outs=1),
    encoder=dict(num_layers=2, layer_cfg=dict(self_attn_cfg=attn, ffn_cfg=ffn)),
    decoder=dict(
        num_layers=2,
        layer_cfg=dict(self_attn_cfg=attn, cross_attn_cfg=attn, ffn_cfg=ffn,
                       beta=1.0, init_scale=0.5),
        return_intermediate=True),
    positional_encoding=dict(num_feats=embed_dims // 2, normalize=True),
    bbox_head=dict(
        type='SMCADETRHead',
        num_classes=num_classes,
        embed_dims=embed_dims,
        loss_cls=dict(type='CrossEntropyLoss', bg_cls_weight=0.1, use_sigmoid=False,
                      loss_weight=1.0, class_weight=1.0),
        loss_bbox=dict(type='L1Loss', loss_weight=5.0),
        loss_iou=dict(type='GIoULoss', loss_weight=2.0)),
    train_cfg=dict(
        assigner=dict(
            type='HungarianAssigner',
            match_costs=[
                dict(type='ClassificationCost', weight=1.),
                dict(type='BBoxL1Cost', weight=5.0, box_format='xywh'),
                dict(type='IoUCost', iou_mode='giou', weight=2.0)
            ])),
    test_cfg=dict(max_per_img=30))

# 4 epochs of the default ToyVID (1920 frames, 240 iterations each).
max_epochs = 4
train_cfg = dict(type='EpochBasedTrainLoop', max_epochs=max_epochs, val_interval=1)
val_cfg = dict(type='ValLoop')
test_cfg = dict(type='TestLoop')
param_scheduler = [
    dict(type='LinearLR', start_factor=0.01, by_epoch=False, begin=0, end=100),
    dict(type='MultiStepLR', by_epoch=True, milestones=[3], gamma=0.1)
]
optim_wrapper = dict(
    type='OptimWrapper',
    optimizer=dict(type='AdamW', lr=3e-4, weight_decay=1e-4),
    clip_grad=dict(max_norm=1.0, norm_type=2))
default_hooks = dict(
    logger=dict(interval=20),
    checkpoint=dict(interval=max_epochs, max_keep_ckpts=1))
auto_scale_lr = dict(enable=False, base_batch_size=8)
randomness = dict(seed=0)
