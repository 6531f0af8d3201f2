# SMCA-DETR, single scale (Gao et al., "Fast Convergence of DETR with Spatially Modulated
# Co-Attention", ICCV 2021), ResNet-50, COCO: mmdet's DETR recipe with the decoder's
# cross-attention spatially modulated and boxes predicted relative to the query centres, on the
# SMCA paper's 50-epoch schedule (lr x0.1 after epoch 40). 300 queries and a sigmoid focal
# classification loss as mmdet's Conditional DETR config (the same schedule and era); these two
# settings follow our reading of the SMCA release and were not checked against it offline.
# The paper's multi-scale encoder / scale selection is not built.
_base_ = ['mmdet::detr/detr_r50_8xb2-150e_coco.py']
custom_imports = dict(imports=['ssga_mmdet'], allow_failed_imports=False)

model = dict(
    type='SMCADETR',
    num_queries=300,
    decoder=dict(
        layer_cfg=dict(  # SMCATransformerDecoderLayer: DETR's layer plus the spatial prior
            beta=1.0,  # G = exp(-dx^2 / (beta s_w^2) - dy^2 / (beta s_h^2)), normalised coords
            init_scale=0.5)),
    bbox_head=dict(
        type='SMCADETRHead',
        loss_cls=dict(
            _delete_=True,
            type='FocalLoss',
            use_sigmoid=True,
            gamma=2.0,
            alpha=0.25,
            loss_weight=2.0)),
    train_cfg=dict(
        assigner=dict(
            type='HungarianAssigner',
            match_costs=[
                dict(type='FocalLossCost', weight=2.0),
                dict(type='BBoxL1Cost', weight=5.0, box_format='xywh'),
                dict(type='IoUCost', iou_mode='giou', weight=2.0)
            ])),
    test_cfg=dict(max_per_img=100))

max_epochs = 50
train_cfg = dict(type='EpochBasedTrainLoop', max_epochs=max_epochs, val_interval=1)
param_scheduler = [
    dict(type='MultiStepLR', begin=0, end=max_epochs, by_epoch=True, milestones=[40], gamma=0.1)
]
