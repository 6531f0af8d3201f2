# Written by tools/misc/update_model_zoo.py from the configs in this folder and
# the ToyVID study; rerun it rather than editing.
Collections:
- Name: SSGA-Net
  Metadata:
    Training Data: ImageNet VID + DET, ToyVID
    Training Techniques:
    - AdamW
    - Gradient Clip
    - Frozen base detector
    Architecture:
    - Stepwise global-local aggregation
    - RoIAlign
    - Multi-head cross-attention
    - Dynamic stop
  Paper:
    URL: https://arxiv.org/abs/2405.18857
    Title: 'SSGA-Net: Stepwise Spatial Global-local Aggregation Networks for Autonomous Driving'
  README: configs/ssga/README.md
  Code:
    URL: ssga_mmdet/models/ssga/ssga_video_detector.py
    Version: v0.1.0
Models:
- Name: ssga-rois_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid
  In Collection: SSGA-Net
  Config: configs/ssga/ssga-rois_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py
  Metadata:
    Training Data: ToyVID
    Iterations: 600
  Weights: not released
- Name: ssga_conditional-detr_r50_8xb1-7e_imagenetvid
  In Collection: SSGA-Net
  Config: configs/ssga/ssga_conditional-detr_r50_8xb1-7e_imagenetvid.py
  Metadata:
    Training Data: ImageNet VID + DET
    Epochs: 7
  Weights: not released
- Name: ssga_dab-detr_r50_8xb1-7e_imagenetvid
  In Collection: SSGA-Net
  Config: configs/ssga/ssga_dab-detr_r50_8xb1-7e_imagenetvid.py
  Metadata:
    Training Data: ImageNet VID + DET
    Epochs: 7
  Weights: not released
- Name: ssga_deformable-detr_r50_8xb1-7e_imagenetvid
  In Collection: SSGA-Net
  Config: configs/ssga/ssga_deformable-detr_r50_8xb1-7e_imagenetvid.py
  Metadata:
    Training Data: ImageNet VID + DET
    Epochs: 7
  Weights: not released
- Name: ssga_dino-3scale_r18-tiny_1xb4-300iter_toyvid
  In Collection: SSGA-Net
  Config: configs/ssga/ssga_dino-3scale_r18-tiny_1xb4-300iter_toyvid.py
  Metadata:
    Training Data: ToyVID
    Iterations: 300
  Results:
  - Task: Video Object Detection
    Dataset: ToyVID
    Metrics:
      box AP: 24.5
      box AP@0.5: 33.5
      box AP@0.5 (degraded frames): 21.0
      box AP@0.5 (clean frames): 38.9
      VID AP@0.5: 33.7
  Weights: not released
- Name: ssga_dino-4scale_r50_8xb1-7e_imagenetvid
  In Collection: SSGA-Net
  Config: configs/ssga/ssga_dino-4scale_r50_8xb1-7e_imagenetvid.py
  Metadata:
    Training Data: ImageNet VID + DET
    Epochs: 7
  Weights: not released
- Name: ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid
  In Collection: SSGA-Net
  Config: configs/ssga/ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py
  Metadata:
    Training Data: ToyVID
    Iterations: 600
  Results:
  - Task: Video Object Detection
    Dataset: ToyVID
    Metrics:
      box AP: 26.7
      box AP@0.5: 43.0
      box AP@0.5 (degraded frames): 34.5
      box AP@0.5 (clean frames): 46.8
      VID AP@0.5: 43.1
  Weights: not released
- Name: ssga_faster-rcnn_r50_fpn_8xb1-7e_imagenetvid
  In Collection: SSGA-Net
  Config: configs/ssga/ssga_faster-rcnn_r50_fpn_8xb1-7e_imagenetvid.py
  Metadata:
    Training Data: ImageNet VID + DET
    Epochs: 7
  Weights: not released
- Name: ssga_smca-detr_r50_8xb1-7e_imagenetvid
  In Collection: SSGA-Net
  Config: configs/ssga/ssga_smca-detr_r50_8xb1-7e_imagenetvid.py
  Metadata:
    Training Data: ImageNet VID + DET
    Epochs: 7
  Weights: not released
