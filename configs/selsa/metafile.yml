# Written by tools/misc/update_model_zoo.py from the configs in this folder and
# the ToyVID study; rerun it rather than editing.
Collections:
- Name: SELSA
  Metadata:
    Training Data: ImageNet VID + DET, ToyVID
    Training Techniques:
    - SGD with Momentum
    Architecture:
    - ResNet
    - Sequence level semantics aggregation
  Paper:
    URL: https://arxiv.org/abs/1907.06390
    Title: Sequence Level Semantics Aggregation for Video Object Detection
  README: configs/selsa/README.md
  Code:
    URL: ssga_mmdet/models/selsa/selsa_video_detector.py
    Version: v0.1.0
Models:
- Name: selsa_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid
  In Collection: SELSA
  Config: configs/selsa/selsa_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py
  Metadata:
    Training Data: ToyVID
    Iterations: 600
  Results:
  - Task: Video Object Detection
    Dataset: ToyVID
    Metrics:
      box AP: 21.6
      box AP@0.5: 35.3
      box AP@0.5 (degraded frames): 20.1
      box AP@0.5 (clean frames): 41.3
      VID AP@0.5: 35.4
  Weights: not released
- Name: selsa_faster-rcnn_r50_fpn_8xb1-7e_imagenetvid
  In Collection: SELSA
  Config: configs/selsa/selsa_faster-rcnn_r50_fpn_8xb1-7e_imagenetvid.py
  Metadata:
    Training Data: ImageNet VID + DET
    Epochs: 7
  Weights: not released
