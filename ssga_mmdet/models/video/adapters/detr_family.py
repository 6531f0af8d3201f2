"""DETR-family detectors (DETR, Deformable DETR, Conditional/DAB-DETR, DINO, ...) through
mmdet's ``DetectionTransformer`` API: ``forward_transformer`` then the bbox head."""
import inspect
from typing import Dict, List, Optional, Tuple

import torch
from mmcv.ops import batched_nms
from mmdet.models.layers import inverse_sigmoid
from mmdet.structures import DetDataSample
from mmdet.structures.bbox import bbox_cxcywh_to_xyxy
from mmengine.structures import InstanceData
from torch import Tensor, nn

from ..frame_objects import FrameObjects
from .base import DetectorAdapter


class DETRFamilyAdapter(DetectorAdapter):
    """dE_0 are the last decoder layer's hidden states, B_0 its normalised cxcywh boxes;
    stages refine boxes in logit space like Deformable DETR's iterative refinement; stage
    losses use the base head's ``loss_by_feat_single`` (its Hungarian matcher and losses) and
    results its ``_predict_by_feat_single``. DINO's denoising queries are left out.

    Args:
        stage_gt_repeats (int): K, how many times each ground truth enters the stages'
            Hungarian matching (H-DETR's one-to-many matching): 1 (the paper's, the base's
            own loss) gives a stage one positive object per ground truth; K > 1 gives it up
            to K, so the refined classifier is trained on K times as many object-to-class
            pairs, and no longer learns to silence duplicates: the model's detections then
            go through NMS (``nms``), as an R-CNN's do, whether or not a stage ran (so
            ``max_stages=0`` scores the base with the same post-processing).
        nms (dict): mmcv ``batched_nms`` config of the detections when
            ``stage_gt_repeats`` > 1 (mmdet's R-CNN test IoU).
    """

    def __init__(self, detector: nn.Module, stage_gt_repeats: int = 1,
                 nms: dict = dict(type='nms', iou_threshold=0.5)):
        super().__init__(detector)
        if stage_gt_repeats < 1:
            raise ValueError(f'stage_gt_repeats must be >= 1, got {stage_gt_repeats}')
        self.stage_gt_repeats = stage_gt_repeats
        self.nms = nms
        head = detector.bbox_head
        self.embed_dims = detector.embed_dims
        self.cls_out_channels = head.cls_out_channels
        self.classifier_modules = (
            ('bbox_head.cls_branches', ) if hasattr(head, 'cls_branches') else
            ('bbox_head.fc_cls', ))
        self._forward_args = [
            p for p in inspect.signature(head.forward).parameters if p != 'self']

    @property
    def base_classifier(self) -> nn.Linear:
        head = self.detector.bbox_head
        if hasattr(head, 'cls_branches'):
            # With as_two_stage there is one more branch (the encoder's) after the decoder's.
            return head.cls_branches[self.detector.decoder.num_layers - 1]
        return head.fc_cls

    def frame_objects(self, feats: Tuple[Tensor, ...], data_samples: List[DetDataSample],
                      with_loss: bool = False) -> Tuple[FrameObjects, Optional[Dict]]:
        head = self.detector.bbox_head
        head_inputs = self.detector.forward_transformer(feats, data_samples)
        losses = head.loss(**head_inputs, batch_data_samples=data_samples) if with_loss else None
        all_cls, all_boxes = head(**{k: head_inputs[k] for k in self._forward_args})
        hidden = head_inputs['hidden_states']  # (num_layers, B, Q, D)
        dn_meta = head_inputs.get('dn_meta')
        if dn_meta is not None:  # DINO in training: denoising queries come first
            num_dn = dn_meta['num_denoising_queries']
            hidden, all_cls, all_boxes = (t[:, :, num_dn:] for t in (hidden, all_cls, all_boxes))
        img_wh = torch.stack([
            hidden.new_tensor(s.metainfo['img_shape'][::-1]).repeat(2) for s in data_samples])
        state = dict(img_wh=img_wh[:, None, :])  # (B, 1, 4): w, h, w, h of each image
        frame = FrameObjects(
            feats=tuple(feats), embeds=hidden[-1], boxes=all_boxes[-1], boxes_xyxy=None,
            logits=all_cls[-1], scores=self.scores(all_cls[-1]), state=state)
        frame.boxes_xyxy = self.to_xyxy(frame.boxes, frame)
        return frame, losses

    def to_xyxy(self, boxes: Tensor, frame: FrameObjects) -> Tensor:
        return bbox_cxcywh_to_xyxy(boxes) * frame.state['img_wh']

    def refine(self, boxes: Tensor, deltas: Tensor, alpha: float, frame: FrameObjects) -> Tensor:
        return (alpha * inverse_sigmoid(boxes) + deltas).sigmoid()

    def scores(self, logits: Tensor) -> Tensor:
        if self.detector.bbox_head.loss_cls.use_sigmoid:
            return logits.sigmoid().max(-1).values
        return logits.softmax(-1)[..., :-1].max(-1).values

    def class_probs(self, logits: Tensor) -> Tensor:
        if self.detector.bbox_head.loss_cls.use_sigmoid:
            return logits.sigmoid()
        return logits.softmax(-1)

    def stage_loss(self, stage: dict, frame: FrameObjects,
                   data_samples: List[DetDataSample], index: int = 0) -> Dict[str, Tensor]:
        gts = [InstanceData.cat([s.gt_instances] * self.stage_gt_repeats)
               if self.stage_gt_repeats > 1 else s.gt_instances for s in data_samples]
        loss_cls, loss_bbox, loss_iou = self.detector.bbox_head.loss_by_feat_single(
            stage['logits'], stage['boxes'], gts, [s.metainfo for s in data_samples])
        return dict(loss_cls=loss_cls, loss_bbox=loss_bbox, loss_iou=loss_iou)

    def predict(self, logits: Tensor, boxes: Tensor, deltas: Optional[Tensor],
                frame: FrameObjects, data_samples: List[DetDataSample],
                rescale: bool = True) -> List[InstanceData]:
        head = self.detector.bbox_head
        results = [head._predict_by_feat_single(logits[b], boxes[b], s.metainfo, rescale)
                   for b, s in enumerate(data_samples)]
        if self.stage_gt_repeats == 1:
            return results
        return [r[batched_nms(r.bboxes, r.scores, r.labels, self.nms)[1]] if len(r) else r
                for r in results]
