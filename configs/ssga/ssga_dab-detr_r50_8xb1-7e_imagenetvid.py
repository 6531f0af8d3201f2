# SSGA on DAB-DETR with ResNet-50 on ImageNet VID + DET, 300 queries; the paper's recipe
# (finetune 7 epochs, base frozen but for its classifiers, 4 past frames, delta 0.9)
# is in ../_base_/ssga_imagenetvid.py.
_base_ = '../_base_/ssga_imagenetvid.py'

model = dict(
    detector=dict(
        config='mmdet::dab_detr/dab-detr_r50_8xb2-50e_coco.py',
        backbone=dict(init_cfg=None),  # weights come from load_from, not ImageNet
        bbox_head=dict(num_classes=30)),
    ssga_head=dict(  # its single C5 level
        roi_extractor=dict(featmap_strides=[32])))
