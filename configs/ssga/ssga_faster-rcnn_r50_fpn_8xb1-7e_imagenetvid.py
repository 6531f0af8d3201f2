# SSGA on Faster R-CNN (FPN) with ResNet-50 on ImageNet VID + DET; the paper's recipe
# (finetune 7 epochs, base frozen but for its classifiers, 4 past frames, delta 0.9)
# is in ../_base_/ssga_imagenetvid.py.
_base_ = '../_base_/ssga_imagenetvid.py'

model = dict(
    detector=dict(
        config='mmdet::faster_rcnn/faster-rcnn_r50_fpn_1x_coco.py',
        backbone=dict(init_cfg=None),  # weights come from load_from, not ImageNet
        roi_head=dict(bbox_head=dict(num_classes=30))),
    adapter=dict(num_objects=300),  # refine the top-300 proposals, not all 1000
    ssga_head=dict(
        hidden_dims=256,  # aggregate the 1024-d RoI embeddings in 256-d: ~1 GFLOP a stage
        roi_extractor=dict(featmap_strides=[4, 8, 16, 32])))
