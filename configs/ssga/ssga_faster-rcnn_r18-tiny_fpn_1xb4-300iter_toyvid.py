# SSGA finetune of the ToyVID base detector (step 2 of the two-step recipe): 4 stages refine
# its top-100 objects with the 4 previous frames. Unlike the paper's recipe (and the ImageNet
# VID configs) the base is frozen whole, classifier included, so that +SSGA is compared with
# exactly the detector it was trained on.
_base_ = ['../_base_/datasets/toy_vid.py', 'mmdet::_base_/default_runtime.py']
custom_imports = dict(imports=['ssga_mmdet'], allow_failed_imports=False)

num_stages = {{_base_.num_ref_frames}}
model = dict(
    type='SSGAVideoDetector',
    detector=dict(config='{{ fileDirname }}/../toy/faster-rcnn_r18-tiny_fpn_1xb8-4e_toyvid.py'),
    adapter=dict(num_objects=100),
    frozen_detector=True,
    unfrozen_detector_modules=[],
    stage_order={{_base_.stage_order}},
    ssga_head=dict(
        num_stages=num_stages,
        num_heads=8,
        # The lean stage: aggregation in 128-d with sigma in that width and a linear N_box
        # (tools/analysis_tools/get_flops.py --shape 128 128 counts it). The neighbour's RoI
        # is embedded by the base's own frozen box head (so it takes the RoI that head reads,
        # 7 x 7 at 64 channels) rather than by a new grouped conv learnt on the 96 finetune
        # videos alone: on every study dataset that conv's stages grew more confident on val
        # frames where they were no more accurate (stage_diagnostics.py), and the base head's
        # features gained more on degraded frames and lost less on clean ones, at the price
        # of the head's FCs per stage (the study report's "Stage labels and local features"
        # and "Speed").
        hidden_dims=128,
        sigma_in_hidden=True,
        linear_reg=True,
        local_features='base_head',
        roi_extractor=dict(
            type='SingleRoIExtractor',
            roi_layer=dict(type='RoIAlign', output_size=7, sampling_ratio=2),
            out_channels=64,
            featmap_strides=[4, 8, 16, 32]),
        # Stage i reads the neighbour's own base box that overlaps the current box best (the
        # enlarged glimpse only where none reaches IoU 0.5): the base head then embeds an RoI
        # of the kind it was trained on, the object as the base saw it in that frame. Against
        # the glimpse it gained on degraded and clean frames on every study dataset (the
        # study's `glimpse` ablation).
        glimpse_scales=(3.0, 2.0, 1.5, 1.0),
        roi_source='matched',
        ffn_ratio=2,
        test_cfg=dict(delta=0.9, stop_on='scores', max_stages=None)))
# The base detector's checkpoint (step 1); tools/run_toy_demo.sh passes it.
load_from = None

# 300 iterations of 4 key frames (each with 4 references): about 4 minutes on 2 cores.
max_iters = 300
train_cfg = dict(type='IterBasedTrainLoop', max_iters=max_iters, val_interval=max_iters)
val_cfg = dict(type='ValLoop')
test_cfg = dict(type='TestLoop')
param_scheduler = [
    dict(type='LinearLR', start_factor=0.01, by_epoch=False, begin=0, end=50),
    dict(type='MultiStepLR', by_epoch=False, milestones=[250], gamma=0.1)
]
optim_wrapper = dict(
    type='OptimWrapper',
    optimizer=dict(type='AdamW', lr=5e-4, weight_decay=1e-4),
    clip_grad=dict(max_norm=1.0))
custom_hooks = [dict(type='DynamicStopHook')]  # reports stages used; settings: test_cfg
default_hooks = dict(
    logger=dict(interval=20),
    checkpoint=dict(by_epoch=False, interval=max_iters, max_keep_ckpts=1))
log_processor = dict(by_epoch=False)
randomness = dict(seed=0)
