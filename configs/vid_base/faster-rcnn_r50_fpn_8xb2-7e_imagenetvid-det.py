# Step 1 of the two-step recipe (docs/two_step_recipe.md): mmdet's Faster R-CNN R-50 FPN
# trained single-frame on ImageNet VID + DET (30 classes). A plain mmdet detector: its
# checkpoint is what configs/ssga/ssga_faster-rcnn_r50_fpn_8xb1-7e_imagenetvid.py finetunes
# (--cfg-options load_from=...), built from the same mmdet config.
# Start from COCO: convert a COCO checkpoint to the 30 classes with
# tools/model_converters/coco_to_vid_classes.py and pass it as load_from.
_base_ = [
    'mmdet::faster_rcnn/faster-rcnn_r50_fpn_1x_coco.py', './_base_/imagenet_vid_det_frames.py'
]
custom_imports = dict(imports=['ssga_mmdet'], allow_failed_imports=False)  # VIDMetric

model = dict(roi_head=dict(bbox_head=dict(num_classes=30)))

train_dataloader = dict(batch_size=2, num_workers=4, dataset={{_base_.vid_det_train_dataset}})
val_dataloader = dict(dataset={{_base_.vid_det_val_dataset}})
test_dataloader = val_dataloader
val_evaluator = {{_base_.vid_det_evaluator}}
test_evaluator = val_evaluator

# 7 epochs (the video finetune's length), lr drops after the 5th and 6th; SGD at lr 0.01
# for batch 16, half mmdet's COCO lr since training starts from COCO weights.
max_epochs = 7
train_cfg = dict(max_epochs=max_epochs, val_interval=max_epochs)
param_scheduler = [
    dict(type='LinearLR', start_factor=0.001, by_epoch=False, begin=0, end=500),
    dict(type='MultiStepLR', begin=0, end=max_epochs, by_epoch=True, milestones=[5, 6],
         gamma=0.1)
]
optim_wrapper = dict(optimizer=dict(lr=0.01))
auto_scale_lr = dict(enable=False, base_batch_size=16)
# A COCO checkpoint converted to the 30 VID classes (none: ImageNet backbone only).
load_from = None
