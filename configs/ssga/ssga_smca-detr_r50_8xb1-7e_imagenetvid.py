# SSGA on SMCA-DETR (single scale) with ResNet-50, ImageNet VID + DET, the paper's recipe:
# finetune for 7 epochs from a base detector checkpoint with the base frozen but for its
# classification heads, 300 queries, 4 past frames (descending order), dynamic stop at delta 0.9.
_base_ = [
    '../_base_/datasets/imagenet_vid.py', '../_base_/schedules/ssga_finetune_7e.py',
    'mmdet::_base_/default_runtime.py'
]
custom_imports = dict(imports=['ssga_mmdet'], allow_failed_imports=False)

model = dict(
    type='SSGAVideoDetector',
    detector=dict(
        config='{{ fileDirname }}/../smca_detr/smca-detr_r50_8xb2-50e_coco.py',
        # weights come from load_from below, not from an ImageNet download
        backbone=dict(init_cfg=None),
        bbox_head=dict(num_classes=30)),
    frozen_detector=True,
    stage_order={{_base_.stage_order}},
    ssga_head=dict(
        num_stages={{_base_.num_ref_frames}},
        roi_extractor=dict(
            type='SingleRoIExtractor',
            roi_layer=dict(type='RoIAlign', output_size=7, sampling_ratio=2),
            out_channels=256,
            featmap_strides=[32]),
        glimpse_scales=(3.0, 2.0, 1.5, 1.0),
        test_cfg=dict(delta=0.9, max_stages=None)))
custom_hooks = [dict(type='DynamicStopHook', delta=0.9)]
# A checkpoint of the base detector (COCO-pretrained, or trained single-frame on VID + DET):
# pass it with --cfg-options load_from=PATH.
load_from = None
