# SSGA finetune of the ToyVID DINO base detector (step 2 of the two-step recipe): the toy
# Faster R-CNN's SSGA recipe (4 stages, base frozen whole) on DINO's 50 queries for 300 iterations,
# sampling RoIs on its three 128-channel levels (strides 8/16/32) through the stage's own grouped
# conv (a DETR has no box head to embed them with), at a DETR's learning rate (mmdet's DINO
# trains at 1e-4, the paper finetunes at 2e-4): at the Faster R-CNN recipe's 5e-4 the stages'
# training losses on DINO did not fall, and higher rates lost the base's accuracy.
# A neighbour query's own decoder state as L_i (`local_features='neighbour_embeds'`, the toy
# Faster R-CNN's) lost clean-frame AP on DINO where the grouped conv did not.
# The stages learn from each ground truth matched four times (H-DETR's one-to-many matching,
# `stage_gt_repeats`): under the base's one-to-one loss a stage saw about two positive
# objects a frame, where the toy Faster R-CNN's stages see about thirty, and its class
# probability on degraded frames did not move (study note); the detections then go through
# NMS, and the study scores the DINO base with that NMS too (`max_stages=0`).
_base_ = ['./ssga-rois_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py']

model = dict(
    # the whole base comes from load_from: its backbone's own start is not read
    detector=dict(config='{{ fileDirname }}/../toy/dino-3scale_r18-tiny_1xb8-8e_toyvid.py',
                  backbone=dict(init_cfg=None)),
    # DETR-family objects are its queries: nothing to pick
    adapter=dict(_delete_=True, stage_gt_repeats=4),
    ssga_head=dict(
        local_features='roi_conv',
        roi_source='glimpse',  # the Faster R-CNN's matched RoIs are not measured on DINO
        confident_matches_only=False,  # it gates matched boxes: a glimpse has none
        roi_extractor=dict(roi_layer=dict(output_size=5, sampling_ratio=1), out_channels=128,
                           featmap_strides=[8, 16, 32])))
optim_wrapper = dict(optimizer=dict(lr=1e-4))
# 300 iterations: 600 and 1000 measured no better on degraded frames (one finetune seed each,
# within the seeds' spread: study note), at half or a third of the time
max_iters = 300
train_cfg = dict(max_iters=max_iters, val_interval=max_iters)
param_scheduler = [
    dict(type='LinearLR', start_factor=0.01, by_epoch=False, begin=0, end=50),
    dict(type='MultiStepLR', by_epoch=False, milestones=[max_iters - 50], gamma=0.1)
]
default_hooks = dict(checkpoint=dict(interval=max_iters))
