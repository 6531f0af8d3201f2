"""SSGAVideoDetector around mmdet's own DETR-family configs: training step, online inference,
memory, reconfiguration — on CPU with tiny inputs."""
import sys
from pathlib import Path

import pytest
import torch
from mmdet.registry import MODELS
from mmdet.structures import DetDataSample, TrackDataSample
from mmengine.structures import InstanceData

import ssga_mmdet  # noqa: F401

sys.path.insert(0, str(Path(__file__).parent))
from online_checks import check_past_only_and_reset  # noqa: E402
from tiny_models import tiny_detector_cfg  # noqa: E402

H = W = 64
STRIDES = {'detr': [32], 'conditional_detr': [32], 'dab_detr': [32]}  # single-scale; others 8..64
DETR_FAMILY = ['detr', 'deformable_detr', 'deformable_detr_refine', 'deformable_detr_two_stage',
               'conditional_detr', 'dab_detr', 'dino']


def build(name='deformable_detr', num_stages=2, wrapper=None, **head):
    torch.manual_seed(0)
    head = {**dict(num_stages=num_stages, glimpse_scales=(2.0, 1.5, 1.2, 1.0)[-num_stages:],
                   roi_extractor=dict(
                       type='SingleRoIExtractor', out_channels=256,
                       roi_layer=dict(type='RoIAlign', output_size=7, sampling_ratio=2),
                       featmap_strides=STRIDES.get(name, [8, 16, 32, 64]))), **head}
    model = MODELS.build(dict(type='SSGAVideoDetector', detector=tiny_detector_cfg(name),
                              ssga_head=head, **(wrapper or {})))
    model.init_weights()  # as the Runner does: some mmdet parameters start uninitialised
    return model


def frame_sample(frame_id, video_id=1, img_id=None, with_gt=True):
    meta = dict(img_id=frame_id if img_id is None else img_id, frame_id=frame_id,
                video_id=video_id, img_shape=(H, W), ori_shape=(H, W), scale_factor=(1., 1.),
                batch_input_shape=(H, W), pad_shape=(H, W))
    sample = DetDataSample(metainfo=meta)
    if with_gt:
        sample.gt_instances = InstanceData(
            bboxes=torch.tensor([[10., 12., 30., 40.], [35., 5., 60., 30.]]),
            labels=torch.tensor([1, 2]))
    return sample


def train_sample(key_frame, ref_frames):
    track = TrackDataSample()
    track.video_data_samples = [frame_sample(key_frame)] + [
        frame_sample(f, img_id=key_frame if f == key_frame else f) for f in ref_frames]
    track.set_metainfo(dict(key_frames_inds=[0],
                            ref_frames_inds=list(range(1, len(ref_frames) + 1))))
    return track


def clip(num_frames, video_id=1, start=0):
    track = TrackDataSample()
    track.video_data_samples = [frame_sample(start + t, video_id, img_id=video_id * 100 + t,
                                             with_gt=False) for t in range(num_frames)]
    return track


def perturb_stages(model, scale=0.02):
    """Give the zero-initialised stage layers weights, as training would."""
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in model.ssga_head.parameters():
            p.add_(torch.randn(p.shape, generator=gen) * scale)


class Predictions(list):
    """(bboxes, scores) per frame, and ``stages``: the stages each frame ran, as the
    predicted samples report them (``metainfo['stages_used']``)."""
    stages: list


def predict_clip(model, images, track):
    model.eval()
    with torch.no_grad():
        out = model.predict(images[None], [track])[0]
    result = Predictions((s.pred_instances.bboxes.clone(), s.pred_instances.scores.clone())
                         for s in out)
    result.stages = [s.metainfo['stages_used'] for s in out]
    return result


@pytest.mark.parametrize('name', DETR_FAMILY)
def test_train_step_and_online_predict_for_each_detr_family_config(name):
    model = build(name)
    model.train()
    inputs = torch.randn(2, 3, 3, H, W)
    losses = model(inputs, [train_sample(5, [3, 4]), train_sample(0, [0, 0])], mode='loss')
    for stage in (1, 2):
        assert {f's{stage}.loss_cls', f's{stage}.loss_bbox', f's{stage}.loss_iou'} <= set(losses)
    total = sum(v for k, v in losses.items() if 'loss' in k)
    assert torch.isfinite(total)
    total.backward()
    with_grad = {n for n, p in model.named_parameters() if p.grad is not None}
    assert any(n.startswith('ssga_head.stages.1.') for n in with_grad)
    classifier = model.adapter.classifier_modules[0]
    assert all(n.startswith('ssga_head.') or n.startswith(f'detector.{classifier}')
               for n in with_grad), sorted(with_grad)[:5]
    assert not any(n.startswith('detector.backbone') for n in with_grad)

    track = predict_clip(model, torch.randn(3, 3, H, W), clip(3))
    assert len(track) == 3 and all(b.shape == (10, 4) for b, _ in track)


def test_untrained_stages_reproduce_the_base_detector():
    model = build(num_stages=2)
    model.ssga_head.delta = 1.0  # run every stage
    model.eval()
    images = torch.randn(3, 3, H, W)
    ssga = predict_clip(model, images, clip(3))
    assert ssga.stages == [2, 2, 2]
    for t in range(3):
        base = model.detector.predict(images[t:t + 1], [frame_sample(t, with_gt=False)])
        assert torch.allclose(base[0].pred_instances.bboxes, ssga[t][0], atol=1e-4)
        assert torch.allclose(base[0].pred_instances.scores, ssga[t][1], atol=1e-5)


def test_frame_by_frame_equals_causal_clip_call():
    model = build(num_stages=2)
    perturb_stages(model)
    model.ssga_head.delta = 1.0
    images = torch.randn(4, 3, H, W)
    whole = predict_clip(model, images, clip(4))
    one_by_one = []
    for t in range(4):
        one_by_one += predict_clip(model, images[t:t + 1], clip(1, start=t))
    for (b1, s1), (b2, s2) in zip(whole, one_by_one):
        assert torch.equal(b1, b2) and torch.equal(s1, s2)


def test_memory_resets_between_videos_and_reads_only_past_frames():
    model = build(num_stages=2)
    perturb_stages(model)
    model.ssga_head.delta = 1.0
    check_past_only_and_reset(lambda images, video: predict_clip(
        model, images, clip(len(images), video_id=video)), H, W)


def test_delta_controls_how_many_stages_run():
    model = build(num_stages=3)
    perturb_stages(model)
    images = torch.randn(4, 3, H, W)
    model.ssga_head.delta = 1.0
    assert predict_clip(model, images, clip(4)).stages == [3, 3, 3, 3]
    model.ssga_head.delta = -1.0
    assert predict_clip(model, images, clip(4)).stages == [1, 1, 1, 1]


def test_a_model_trained_with_four_stages_predicts_with_one_to_four():
    model = build(num_stages=4)
    perturb_stages(model)
    model.ssga_head.delta = 1.0
    images = torch.randn(5, 3, H, W)
    results = {}
    for max_stages in (1, 2, 3, 4):
        model.ssga_head.max_stages = max_stages
        results[max_stages] = predict_clip(model, images, clip(5))
        assert results[max_stages].stages == [max_stages] * 5
    assert not torch.allclose(results[1][4][1], results[4][4][1])
    model.ssga_head.max_stages = 5
    with pytest.raises(ValueError, match='trained with 4 stages'):
        predict_clip(model, images, clip(5))


def test_each_frame_runs_backbone_neck_and_decoder_exactly_once():
    model = build(num_stages=3)
    perturb_stages(model)
    model.ssga_head.delta = 1.0
    calls = {'backbone': 0, 'neck': 0, 'decoder': 0}
    for part in calls:
        getattr(model.detector, part).register_forward_hook(
            lambda *_, part=part: calls.__setitem__(part, calls[part] + 1))
    stages = predict_clip(model, torch.randn(6, 3, H, W), clip(6)).stages
    assert calls == {'backbone': 6, 'neck': 6, 'decoder': 6}
    assert stages == [3] * 6


def test_training_computes_padding_copies_of_the_key_frame_once():
    model = build(num_stages=2)
    calls = []
    model.detector.backbone.register_forward_hook(lambda m, inp, out: calls.append(len(inp[0])))
    model.train()
    model(torch.rand(2, 3, 3, H, W), [train_sample(5, [3, 4]), train_sample(0, [0, 0])],
          mode='loss')
    assert calls == [2, 2]  # the two key frames, then frames 3 and 4 of the first sample


def test_online_inference_rejects_frames_out_of_order_and_batches():
    model = build(num_stages=2)
    images = torch.randn(2, 3, H, W)
    predict_clip(model, images[:1], clip(1, start=3))
    with pytest.raises(ValueError, match='increasing frame order'):
        predict_clip(model, images[:1], clip(1, start=2))
    with pytest.raises(ValueError, match='one video per batch'):
        model.predict(torch.rand(2, 1, 3, H, W), [clip(1), clip(1)])


def test_unknown_head_options_fail_clearly():
    with pytest.raises(TypeError, match='glimpse_scale'):
        build(glimpse_scale=2.0)
    with pytest.raises(ValueError, match='one scale per stage'):
        build(num_stages=3, glimpse_scales=(2.0, 1.0))
    with pytest.raises(ValueError, match='roi_source'):
        build(roi_source='nearest')
    with pytest.raises(ValueError, match='local_features must be one of'):
        build(local_features='base')
    with pytest.raises(ValueError, match="DeformableDETR has none"):  # no box head to embed
        build(local_features='base_head')
    with pytest.raises(ValueError, match="needs roi_source='matched'"):
        build(local_features='neighbour_embeds', roi_extractor=None)
    with pytest.raises(ValueError, match='reads no RoI'):
        build(local_features='neighbour_embeds', roi_source='matched')


def test_neighbour_embeds_on_a_detr_read_the_matched_query_and_keep_no_feature_maps():
    """A DETR's L_i is the neighbour query's decoder embedding whose box overlaps the
    current box best; the memory then holds each frame's query boxes and embeddings only."""
    model = build(num_stages=2, local_features='neighbour_embeds', roi_source='matched',
                  roi_extractor=None)
    model.train()
    losses = model(torch.randn(1, 3, 3, H, W), [train_sample(5, [3, 4])], mode='loss')
    assert torch.isfinite(sum(v for k, v in losses.items() if 'loss' in k))
    perturb_stages(model)
    model.ssga_head.delta = 1.0
    assert predict_clip(model, torch.randn(3, 3, H, W), clip(3)).stages == [2, 2, 2]
    (_, kept), = list(model.memory.frames)[-1:]
    queries = model.detector.num_queries
    assert kept.feats == () and kept.embeds.shape == (1, queries, model.adapter.embed_dims)
    assert kept.boxes_xyxy.shape == (1, queries, 4)


def test_detr_memory_keeps_its_best_scoring_queries():
    """memory_objects=K on a DETR: the memory keeps the K best-scoring queries' boxes and
    decoder embeddings of each frame, and training and online prediction run on them."""
    model = build(num_stages=2, local_features='neighbour_embeds', roi_source='matched',
                  roi_extractor=None, memory_objects=3)
    model.train()
    losses = model(torch.randn(1, 3, 3, H, W), [train_sample(5, [3, 4])], mode='loss')
    assert torch.isfinite(sum(v for k, v in losses.items() if 'loss' in k))
    perturb_stages(model)
    model.ssga_head.delta = 1.0
    frames = torch.randn(3, 3, H, W)
    assert predict_clip(model, frames, clip(3)).stages == [2, 2, 2]
    (frame_id, kept), = list(model.memory.frames)[-1:]
    with torch.no_grad():
        image = frames[frame_id:frame_id + 1]
        frame, _ = model.adapter.frame_objects(model.adapter.extract_feat(image),
                                               [clip(3)[frame_id]])
    best = frame.scores[0].topk(3).indices
    assert kept.embeds.shape == (1, 3, model.adapter.embed_dims)
    torch.testing.assert_close(kept.boxes_xyxy[0], frame.boxes_xyxy[0, best])
    torch.testing.assert_close(kept.embeds[0], frame.embeds[0, best])


def test_matched_roi_source_trains_and_predicts():
    model = build(num_stages=2, roi_source='matched', match_iou_thr=0.3)
    model.train()
    losses = model(torch.randn(1, 3, 3, H, W), [train_sample(5, [3, 4])], mode='loss')
    assert torch.isfinite(sum(v for k, v in losses.items() if 'loss' in k))
    perturb_stages(model)
    model.ssga_head.delta = 1.0
    assert len(predict_clip(model, torch.randn(3, 3, H, W), clip(3))) == 3


class LinearAdapter:
    """The least an adapter must lend the head: xyxy boxes, a classifier, softmax scores."""

    def __init__(self, classifier):
        self.base_classifier = classifier

    def to_xyxy(self, boxes, frame):
        return boxes

    def refine(self, boxes, deltas, alpha, frame):
        return boxes + deltas

    def class_probs(self, logits):
        return logits.softmax(-1)

    def scores(self, logits):
        return logits.softmax(-1)[..., :-1].max(-1).values


@pytest.mark.parametrize('stop_on,stages', [('predictions', 1), ('scores', 1), ('embeds', 3)])
def test_stop_criterion_compares_class_distributions_or_embeddings(stop_on, stages):
    """Stages that move the embeddings but not the prediction: comparing class distributions
    or probabilities stops after the first stage, comparing embeddings (the paper's rule)
    runs on."""
    from ssga_mmdet.models import StepwiseGLAHead
    from ssga_mmdet.models.video.frame_objects import FrameObjects, NeighbourFrame
    torch.manual_seed(0)
    head = StepwiseGLAHead(
        num_stages=3, embed_dims=16, cls_out_channels=3, num_heads=2,
        glimpse_scales=(1.0, 1.0, 1.0),
        roi_extractor=dict(type='SingleRoIExtractor', out_channels=8, featmap_strides=[4],
                           roi_layer=dict(type='RoIAlign', output_size=3, sampling_ratio=2)),
        test_cfg=dict(delta=0.99, stop_on=stop_on))
    for stage in head.stages:
        torch.nn.init.normal_(stage.combine.weight, std=3.0)  # dE moves, N_cls stays zero
    classifier = torch.nn.Linear(16, 3)
    torch.nn.init.zeros_(classifier.weight)  # the same logits for any embedding
    embeds = torch.rand(1, 5, 16)
    boxes = torch.tensor([[[4., 4., 20., 20.]]]).expand(1, 5, 4)
    frame = FrameObjects(feats=(torch.rand(1, 8, 8, 8),), embeds=embeds, boxes=boxes,
                         boxes_xyxy=boxes, logits=classifier(embeds), scores=torch.ones(1, 5))
    neighbours = [NeighbourFrame((torch.rand(1, 8, 8, 8),), boxes) for _ in range(3)]
    outputs = head(frame, neighbours, LinearAdapter(classifier), delta=head.delta)
    assert len(outputs) == stages
    assert not torch.allclose(outputs[0]['embeds'], embeds)
    with pytest.raises(ValueError, match="stop_on must be one of"):
        StepwiseGLAHead(num_stages=1, embed_dims=16, cls_out_channels=3, glimpse_scales=(1.,),
                        test_cfg=dict(stop_on='boxes'))


def test_frozen_base_computes_in_training_what_it_computes_at_test():
    """Deformable DETR has dropout 0.1 in every transformer layer: with the base frozen but
    its classifier training, the frozen layers stay in eval mode, so dE_0 is the same in two
    train-mode passes (and equals the eval-mode one) while the classifier trains."""
    model = build(num_stages=2)
    model.train()
    assert model.detector.training  # the detector object keeps the loss-time branches
    assert not model.detector.encoder.training and not model.detector.backbone.training
    assert model.detector.bbox_head.cls_branches.training and model.ssga_head.training
    inputs = torch.randn(1, 3, 3, H, W)

    def base_embeds():  # dE_0 of the key frame
        clip_ = model.split_clip(inputs, [train_sample(5, [3, 4])])
        return model._key_frame(clip_)[0].embeds

    train_mode = [base_embeds() for _ in range(2)]
    assert torch.equal(train_mode[0], train_mode[1])
    model.eval()
    assert torch.allclose(base_embeds(), train_mode[0])


def test_frozen_parts_unfreeze_only_what_is_named():
    with pytest.raises(ValueError, match='no effect with frozen_detector=False'):
        build(wrapper=dict(frozen_detector=False, unfrozen_detector_modules=['bbox_head']))
    unfrozen = build(wrapper=dict(frozen_detector=False)).train()
    assert unfrozen.detector.encoder.training  # nothing frozen: everything trains
    wholly = build(wrapper=dict(unfrozen_detector_modules=[])).train()
    assert not wholly.trains_detector and not wholly.detector.training


def test_an_empty_frame_is_refused_with_its_path():
    model = build(num_stages=1)
    sample = frame_sample(0, with_gt=False)
    sample.set_metainfo(dict(img_shape=(0, W), img_path='clip/000000.JPEG'))
    with pytest.raises(ValueError, match=r'clip/000000.JPEG: empty image'):
        model.predict_frame(torch.zeros(1, 3, 0, W), sample)
