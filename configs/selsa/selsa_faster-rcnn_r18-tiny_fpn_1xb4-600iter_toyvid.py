# SELSA on the ToyVID base detector, the peer of SSGA's ToyVID finetune: the same base
# checkpoint (load_from), data, 4 past frames per key frame, optimiser and 600 iterations of
# 4 key frames (the schedule is inherited, so the two stay alike).
# What trains is what SELSA trains: its box head (the aggregators and the bbox head's shared
# fcs, classifier and regressor, which SELSA learns jointly with them); the backbone, neck
# and RPN stay frozen, so SELSA and SSGA read the same features and proposals and differ
# only in their heads. Unlike SSGA (whose base is frozen whole), SELSA's own box head is the
# part that aggregates, so freezing it would leave SELSA nothing of its method to learn.
_base_ = '../ssga/ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py'

model = dict(
    _delete_=True,
    type='SELSAVideoDetector',
    detector=dict(config='{{ fileDirname }}/../toy/faster-rcnn_r18-tiny_fpn_1xb8-4e_toyvid.py'),
    adapter=dict(num_objects=100),  # the base's 100 test proposals, key and references
    num_ref_frames={{_base_.num_ref_frames}},  # trained and tested with the 4 past frames
    frozen_detector=True,
    unfrozen_detector_modules=['roi_head.bbox_head'],
    # mmtracking's aggregator: 16 heads, scaled dot-product weights, default initialisation
    # (see SELSAAggregator; the study also trains the paper's cosine and a zero output)
    selsa_head=dict(aggregator=dict(num_heads=16, similarity='dot')))
custom_hooks = []  # SSGA's dynamic stop has nothing to stop here
