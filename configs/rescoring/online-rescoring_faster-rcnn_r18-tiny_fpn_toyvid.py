# The ToyVID base detector run online frame by frame, its scores rescored along box chains
# (../_base_/online_box_rescoring.py). Nothing trains: score the base detector's own
# checkpoint, `tools/test.py THIS_CONFIG BASE_CHECKPOINT`.
_base_ = [
    '../_base_/datasets/toy_vid.py', '../_base_/online_box_rescoring.py',
    'mmdet::_base_/default_runtime.py'
]
custom_imports = dict(imports=['ssga_mmdet'], allow_failed_imports=False)

model = dict(
    type='SingleFrameVideoDetector',
    detector=dict(config='{{ fileDirname }}/../toy/faster-rcnn_r18-tiny_fpn_1xb8-4e_toyvid.py'),
    rescoring={{_base_.rescoring}})
test_cfg = dict(type='TestLoop')
val_cfg = dict(type='ValLoop')
# Nothing trains (SingleFrameVideoDetector refuses to). mmengine's Runner wants a train loop
# and an optimiser beside the dataset base's train_dataloader, which stays so that the same
# --cfg-options (data roots) apply here as to the trained models' configs.
train_cfg = dict(type='IterBasedTrainLoop', max_iters=0)
optim_wrapper = dict(type='OptimWrapper', optimizer=dict(type='SGD', lr=0.0))
