# SSGA's ToyVID model with its detections rescored along box chains
# (../_base_/online_box_rescoring.py): nothing more trains, score the SSGA checkpoint.
_base_ = [
    '../ssga/ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py',
    '../_base_/online_box_rescoring.py'
]
model = dict(rescoring={{_base_.rescoring}})
