# SSGA on Faster R-CNN (FPN) with ResNet-50 on ImageNet VID + DET; the paper's recipe
# (finetune 7 epochs, base frozen but for its classifiers, 4 past frames, delta 0.9)
# is in ../_base_/ssga_imagenetvid.py.
_base_ = '../_base_/ssga_imagenetvid.py'

model = dict(
    detector=dict(
        config='mmdet::faster_rcnn/faster-rcnn_r50_fpn_1x_coco.py',
        backbone=dict(init_cfg=None),  # weights come from load_from, not ImageNet
        roi_head=dict(bbox_head=dict(num_classes=30))),
    # Refine the top-300 proposals, not all 1000. Stage i's objects are foreground from IoU
    # 0.5, 0.6, 0.7, 0.7 with a GT box (Cascade R-CNN's rising thresholds, as the ToyVID
    # config: with 0.5 at every stage the last stage scored loose and tight boxes alike and
    # clean-frame AP75 fell below the base's on every ToyVID dataset; see configs/ssga/README).
    adapter=dict(num_objects=300, stage_iou_thrs=(0.5, 0.6, 0.7, 0.7)),
    ssga_head=dict(
        # The lean stage of the ToyVID study: the 1024-d RoI embeddings are aggregated in
        # 256-d, sigma works in that width and N_box is one linear layer like the base's own
        # fc_reg, so that 4 stages add a small share of the detector's weights; a 5 x 5 RoI
        # with one bilinear sample per bin reads 8x fewer points than 7 x 7 with 2 x 2, the
        # stage's largest cost on CPU (tools/analysis_tools/benchmark.py --breakdown).
        hidden_dims=256,
        sigma_in_hidden=True,
        ffn_ratio=2,
        linear_reg=True,
        roi_extractor=dict(
            roi_layer=dict(output_size=5, sampling_ratio=1),
            featmap_strides=[4, 8, 16, 32])))
