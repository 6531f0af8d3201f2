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
    # Stage i's objects are foreground from IoU 0.5, 0.6, 0.7, 0.7 with a GT box (Cascade
    # R-CNN's rising thresholds): with the R-CNN's 0.5 at every stage the last stage scored
    # the loose and the tight boxes around an object alike, so after NMS a loose one often
    # won, and COCO AP75 on clean val frames fell below the base's.
    # The memory keeps every proposal with the embedding the base head computed from it,
    # and beside them the regressed boxes B_0 of the frame's 20 best-scoring objects, embedded
    # anew: remember, SSGA's one fixed cost per frame, runs the box head on 20 RoIs instead
    # of 100, and every background proposal still finds its match in the next frame. Against
    # all 100 B_0 re-embedded, on each study dataset: about the same degraded-frame accuracy,
    # a little more on clean frames (the study note has the figures; 'regressed' is the
    # other memory). The re-embedded RoIs read 2 x 2 samples per bin, not the base's adaptive
    # ceil(bin size) (up to 5 x 5 on the largest toy boxes): the same embedding within a few
    # percent, for a cheaper pass.
    adapter=dict(num_objects=100, stage_iou_thrs=(0.5, 0.6, 0.7, 0.7),
                 memory_boxes='proposals_and_best', reembed_objects=20,
                 reembed_sampling_ratio=2),
    frozen_detector=True,
    unfrozen_detector_modules=[],
    stage_order={{_base_.stage_order}},
    ssga_head=dict(
        num_stages=num_stages,
        num_heads=8,
        # The lean stage: aggregation in 128-d with sigma in that width and a linear N_box
        # (tools/analysis_tools/get_flops.py --shape 128 128 counts it).
        hidden_dims=128,
        sigma_in_hidden=True,
        linear_reg=True,
        # L_i: the base's own frozen box head's embedding of the neighbour's box that
        # overlaps the current box best (the current object's own embedding where none
        # reaches IoU 0.5), computed once, when the neighbour was the current frame; the
        # memory keeps each frame's 120 boxes and embeddings (above), no feature map. The base head's
        # embedding rather than a new grouped conv learnt on the 96 finetune videos alone: on
        # every study dataset that conv's stages grew more confident on val frames where
        # they were no more accurate (stage_diagnostics.py); the neighbour's matched box
        # rather than the enlarged current box (the paper's glimpse): an RoI of the kind that
        # head was trained on, which gained on degraded and clean frames on every dataset.
        # The same embeddings taken per stage from the neighbour's feature maps are
        # ./ssga-rois_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py (the study's RoI
        # ablations: "matched_rois", "glimpse", "roi_conv").
        local_features='neighbour_embeds',
        roi_source='matched',
        # A current object reads its matched neighbour only where the base scored that box at
        # least as high as the object itself (its own dE_0 elsewhere): a clean frame's match
        # is often its degraded past view, which has nothing to add. Read ungated, the past
        # frames cost clean-frame AP50 on most generated datasets nobody tuned on; gated, they
        # did not, for a little degraded-frame AP50 (issue 16's notes; study-full's
        # 'ungated_match' ablation).
        confident_matches_only=True,
        roi_extractor=None,
        ffn_ratio=2,
        # T = 2: the stages learn to sharpen the base's class probabilities on the training
        # videos, where the frozen base is mostly right; on new videos that over-confidence
        # cost AP on clean frames. Picked among 1.5, 2 and 3 on the three study datasets,
        # then checked on generated datasets not used for the choice; the report's section
        # "The scoring temperature" compares it with T = 1 (the paper's) on every dataset.
        test_cfg=dict(delta=0.9, stop_on='scores', max_stages=None, temperature=2.0)))
# The base detector's checkpoint (step 1); tools/run_toy_demo.sh passes it.
load_from = None

# 600 iterations of 4 key frames (each with 4 references), about 8 minutes on 2 cores: at 300
# the gain on degraded frames moved by up to 5.6 AP50 with the finetune's seed alone on a
# dataset nobody tuned on, and at 600 it was higher on every study dataset (the study note).
max_iters = 600
train_cfg = dict(type='IterBasedTrainLoop', max_iters=max_iters, val_interval=max_iters)
val_cfg = dict(type='ValLoop')
test_cfg = dict(type='TestLoop')
param_scheduler = [
    dict(type='LinearLR', start_factor=0.01, by_epoch=False, begin=0, end=50),
    dict(type='MultiStepLR', by_epoch=False, milestones=[max_iters - 100], gamma=0.1)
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
