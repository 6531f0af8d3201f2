"""The ToyVID DETR-family configs (the DINO base detector and SSGA on it) build from their
files, start from what they say (DINO: the toy Faster R-CNN's backbone) and compute a finite
training loss on a tiny batch, on CPU."""
import os.path as osp

import pytest
import torch
from mmdet.registry import MODELS
from mmdet.structures import DetDataSample, TrackDataSample
from mmengine.config import Config
from mmengine.structures import InstanceData

ROOT = osp.dirname(osp.dirname(osp.abspath(__file__)))
BASE = osp.join(ROOT, 'configs/toy/dino-3scale_r18-tiny_1xb8-8e_toyvid.py')
FASTER_RCNN = osp.join(ROOT, 'configs/toy/faster-rcnn_r18-tiny_fpn_1xb8-4e_toyvid.py')
SSGA = osp.join(ROOT, 'configs/ssga/ssga_dino-3scale_r18-tiny_1xb4-300iter_toyvid.py')
H = W = 64


def frame_sample(frame_id, img_id=None):
    sample = DetDataSample(metainfo=dict(
        img_id=frame_id if img_id is None else img_id, frame_id=frame_id, video_id=1,
        img_shape=(H, W), ori_shape=(H, W), pad_shape=(H, W), batch_input_shape=(H, W),
        scale_factor=(1., 1.)))
    sample.gt_instances = InstanceData(
        bboxes=torch.tensor([[10., 12., 30., 40.], [35., 5., 60., 30.]]),
        labels=torch.tensor([1, 3]))
    return sample


def build(path, backbone_checkpoint=None):
    torch.manual_seed(0)
    cfg = Config.fromfile(path)
    if backbone_checkpoint is not None:
        cfg.model.backbone.init_cfg.checkpoint = backbone_checkpoint
    model = MODELS.build(cfg.model)
    model.init_weights()  # as the Runner does
    model.train()
    return model


@pytest.fixture(scope='module')
def faster_rcnn_checkpoint(tmp_path_factory):
    """A toy Faster R-CNN checkpoint as tools/train.py writes one (weights under state_dict)."""
    torch.manual_seed(1)
    detector = MODELS.build(Config.fromfile(FASTER_RCNN).model)
    path = str(tmp_path_factory.mktemp('faster_rcnn') / 'epoch_4.pth')
    torch.save(dict(state_dict=detector.state_dict(), meta=dict()), path)
    return path, detector


def test_toy_dino_starts_from_the_toy_faster_rcnn_backbone(faster_rcnn_checkpoint):
    path, detector = faster_rcnn_checkpoint
    dino = build(BASE, path)
    theirs = detector.backbone.state_dict()
    mine = dino.backbone.state_dict()
    assert set(mine) == set(theirs)
    assert all(torch.equal(mine[k], theirs[k]) for k in mine)


def check(losses, expected):
    assert expected <= set(losses), sorted(losses)
    for name, value in losses.items():
        if 'loss' in name:
            assert torch.isfinite(value).all(), name
    total = sum(v for k, v in losses.items() if 'loss' in k)
    total.backward()
    return total


def test_toy_dino_trains_a_step(faster_rcnn_checkpoint):
    model = build(BASE, faster_rcnn_checkpoint[0])
    assert model.embed_dims == 128 and model.num_queries == 50
    assert model.num_feature_levels == 3
    losses = model(torch.randn(2, 3, H, W), [frame_sample(0), frame_sample(1)], mode='loss')
    check(losses, {'loss_cls', 'loss_bbox', 'loss_iou', 'enc_loss_cls', 'dn_loss_cls',
                   'd0.loss_cls'})


@pytest.mark.parametrize('refs', [[1, 2, 3, 4], [5, 5, 5, 5]], ids=['past', 'padded'])
def test_ssga_on_toy_dino_trains_a_step(refs):
    model = build(SSGA)
    assert model.ssga_head.num_stages == 4
    key = 5
    track = TrackDataSample()
    track.video_data_samples = [frame_sample(key)] + [
        frame_sample(f, img_id=key if f == key else f) for f in refs]
    track.set_metainfo(dict(key_frames_inds=[0], ref_frames_inds=[1, 2, 3, 4]))
    losses = model(torch.randn(1, 5, 3, H, W), [track], mode='loss')
    check(losses, {f's{i}.{k}' for i in range(1, 5) for k in ('loss_cls', 'loss_bbox',
                                                               'loss_iou')})
    assert not any(k.startswith('base.') for k in losses)  # the base is frozen whole
    assert all(p.grad is None for p in model.detector.parameters())


def one_to_many_adapter(repeats):
    cfg = Config.fromfile(SSGA)
    cfg.model.adapter = dict(stage_gt_repeats=repeats)
    torch.manual_seed(0)
    return MODELS.build(cfg.model).adapter


def on_the_ground_truths(adapter, copies):
    """A stage's output for the frame of ``frame_sample``: ``copies`` queries exactly on each
    ground truth, confident of its class; every other query confident background."""
    sample = frame_sample(0)
    gt = sample.gt_instances
    num_queries, num_classes = 50, adapter.cls_out_channels
    logits = torch.full((1, num_queries, num_classes), -8.)
    boxes = torch.tensor([[0.5, 0.5, 0.1, 0.1]]).repeat(1, num_queries, 1)
    wh = torch.tensor([W, H, W, H], dtype=torch.float)
    cxcywh = torch.cat([(gt.bboxes[:, :2] + gt.bboxes[:, 2:]) / 2,
                        gt.bboxes[:, 2:] - gt.bboxes[:, :2]], 1) / wh
    for g in range(len(gt)):
        for c in range(copies):
            q = g * copies + c
            boxes[0, q] = cxcywh[g]
            logits[0, q, gt.labels[g]] = 8.
    return dict(logits=logits, boxes=boxes), sample


def test_one_to_many_stage_targets_count_every_copy_on_a_ground_truth():
    """With the base's one-to-one matching, of three confident queries on one ground truth two
    are background (a large classification loss); with stage_gt_repeats=3 all three are
    positives, and it is the lone query per ground truth that now leaves positives unmatched."""
    one, many = one_to_many_adapter(1), one_to_many_adapter(3)
    three, sample = on_the_ground_truths(one, 3)
    single, _ = on_the_ground_truths(one, 1)
    o2o_three = one.stage_loss(three, None, [sample])['loss_cls']
    o2m_three = many.stage_loss(three, None, [sample])['loss_cls']
    o2m_single = many.stage_loss(single, None, [sample])['loss_cls']
    assert o2m_three < 0.1 * o2o_three
    assert o2m_three < 0.1 * o2m_single
    boxes = many.stage_loss(three, None, [sample])
    assert boxes['loss_bbox'] < 1e-4 and boxes['loss_iou'] < 1e-4


def test_one_to_many_detections_go_through_nms_whether_or_not_a_stage_ran():
    one, many = one_to_many_adapter(1), one_to_many_adapter(3)
    stage, sample = on_the_ground_truths(one, 3)
    sample.set_metainfo(dict(scale_factor=(1., 1.)))
    for adapter, per_gt in ((one, 3), (many, 1)):
        for deltas in (torch.zeros_like(stage['boxes']), None):
            result = adapter.predict(stage['logits'], stage['boxes'], deltas, None, [sample])[0]
            confident = result[result.scores > 0.5]
            assert len(confident) == 2 * per_gt
            assert sorted(confident.labels.tolist()) == [1] * per_gt + [3] * per_gt


def test_stage_gt_repeats_below_one_is_refused():
    with pytest.raises(ValueError, match='stage_gt_repeats'):
        one_to_many_adapter(0)
