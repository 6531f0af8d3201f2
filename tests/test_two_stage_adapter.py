"""SSGAVideoDetector around mmdet's own Faster R-CNN and Cascade R-CNN configs (shrunk):
training step, exactness of the untrained model, top-K objects, stage targets, online
inference — on CPU with tiny inputs."""
import copy
import sys
from pathlib import Path

import pytest
import torch
from mmdet.registry import MODELS
from mmdet.structures import DetDataSample, TrackDataSample
from mmdet.structures.bbox import bbox_overlaps
from mmengine.structures import InstanceData

import ssga_mmdet  # noqa: F401
from ssga_mmdet.models.video.adapters.two_stage import TwoStageAdapter, check_bbox_head

sys.path.insert(0, str(Path(__file__).parent))
from tiny_models import tiny_detector_cfg  # noqa: E402

H = W = 64
FAMILY = ['faster_rcnn', 'cascade_rcnn']
GT_BOXES = torch.tensor([[10., 12., 30., 40.], [35., 5., 60., 30.]])


def build(name, num_stages=2, frozen_modules=None, adapter=None, **head):
    torch.manual_seed(0)
    head = {**dict(num_stages=num_stages, glimpse_scales=(2.0, 1.5, 1.2, 1.0)[-num_stages:],
                   roi_extractor=dict(
                       type='SingleRoIExtractor', out_channels=256,
                       roi_layer=dict(type='RoIAlign', output_size=7, sampling_ratio=2),
                       featmap_strides=[4, 8, 16, 32])), **head}
    model = MODELS.build(dict(type='SSGAVideoDetector', detector=tiny_detector_cfg(name),
                              ssga_head=head, unfrozen_detector_modules=frozen_modules,
                              adapter=adapter))
    model.init_weights()
    assert isinstance(model.adapter, TwoStageAdapter)
    return model


def frame_sample(frame_id, video_id=1, img_id=None, with_gt=True):
    meta = dict(img_id=frame_id if img_id is None else img_id, frame_id=frame_id,
                video_id=video_id, img_shape=(H, W), ori_shape=(H, W), scale_factor=(1., 1.),
                batch_input_shape=(H, W), pad_shape=(H, W))
    sample = DetDataSample(metainfo=meta)
    if with_gt:
        sample.gt_instances = InstanceData(bboxes=GT_BOXES.clone(), labels=torch.tensor([1, 2]))
    return sample


def train_sample(key_frame, ref_frames):
    track = TrackDataSample()
    track.video_data_samples = [frame_sample(key_frame)] + [
        frame_sample(f, img_id=key_frame if f == key_frame else f) for f in ref_frames]
    track.set_metainfo(dict(key_frames_inds=[0],
                            ref_frames_inds=list(range(1, len(ref_frames) + 1))))
    return track


def clip(num_frames, video_id=1):
    track = TrackDataSample()
    track.video_data_samples = [frame_sample(t, video_id, img_id=video_id * 100 + t,
                                             with_gt=False) for t in range(num_frames)]
    return track


def perturb_stages(model, scale=0.2):
    """Give the zero-initialised stage layers weights, as training would."""
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in model.ssga_head.parameters():
            p.add_(torch.randn(p.shape, generator=gen) * scale)


def assert_same_instances(a, b, exact=True):
    for key in ('bboxes', 'scores', 'labels'):
        x, y = getattr(a, key), getattr(b, key)
        assert x.shape == y.shape, key
        if exact:
            assert torch.equal(x, y), key
        else:
            torch.testing.assert_close(x, y, atol=1e-3, rtol=1e-4, msg=key)


@pytest.mark.parametrize('name', FAMILY)
def test_train_step_gives_every_stage_a_loss_and_grads_only_where_unfrozen(name):
    model = build(name)
    model.train()
    # two samples: the second references its key frame itself (a padded still image)
    tracks = [train_sample(5, [3, 4]), train_sample(7, [7, 6])]
    losses = model.loss(torch.randn(2, 3, 3, H, W), tracks)
    for stage in ('s1', 's2'):
        for key in ('loss_cls', 'loss_bbox', 'acc'):
            assert torch.isfinite(losses[f'{stage}.{key}']).all(), (stage, key)
    assert any(k.startswith('base.') and 'rpn' in k for k in losses)  # the detector's own
    total, _ = model.parse_losses(losses)  # as the runner does (the RPN's are per level)
    total.backward()

    classifiers = tuple(f'detector.{m}.' for m in model.adapter.classifier_modules)
    with_grad = {n for n, p in model.named_parameters() if p.grad is not None}
    assert with_grad, 'no gradients at all'
    assert all(n.startswith(('ssga_head.',) + classifiers) for n in with_grad), \
        sorted(n for n in with_grad if not n.startswith(('ssga_head.',) + classifiers))
    assert f'detector.{model.adapter.classifier_modules[-1]}.weight' in with_grad
    assert any(n.startswith('ssga_head.stages.1.') for n in with_grad)
    assert not any(n.startswith('detector.backbone') for n in with_grad)


def test_wholly_frozen_detector_trains_only_the_head():
    model = build('faster_rcnn', frozen_modules=[])  # no base loss: rpn_head.predict objects
    model.train()
    losses = model.loss(torch.randn(1, 3, 3, H, W), [train_sample(5, [3, 4])])
    assert not any(k.startswith('base.') for k in losses)
    assert all(torch.isfinite(losses[f's{i}.loss_cls']) for i in (1, 2))
    model.parse_losses(losses)[0].backward()
    with_grad = {n for n, p in model.named_parameters() if p.grad is not None}
    assert with_grad and all(n.startswith('ssga_head.') for n in with_grad)


NEIGHBOUR_EMBEDS = dict(local_features='neighbour_embeds', roi_source='matched',
                        roi_extractor=None)
LOCAL_FEATURES = dict(roi_conv=dict(local_features='roi_conv'),
                      base_head=dict(local_features='base_head'),
                      neighbour_embeds=NEIGHBOUR_EMBEDS)


@pytest.mark.parametrize('local_features', list(LOCAL_FEATURES))
@pytest.mark.parametrize('name', FAMILY)
def test_untrained_model_predicts_what_the_base_detector_predicts(name, local_features):
    model = build(name, **LOCAL_FEATURES[local_features])
    model.eval()
    image = torch.randn(1, 3, H, W)
    assert model.detector.test_cfg.rpn.max_per_img <= model.adapter.num_objects  # no top-K
    with torch.no_grad():
        base = model.detector.predict(image, [frame_sample(0)])[0].pred_instances
        model.ssga_head.max_stages = 0  # no stage: the base prediction, exactly
        assert len(base) > 0
        assert_same_instances(model.predict_frame(image, frame_sample(0, video_id=2)), base)

        model.ssga_head.max_stages = None
        frame, _ = model.adapter.frame_objects(model.adapter.extract_feat(image),
                                               [frame_sample(0)])
        neighbours = [model.ssga_head.remember(frame.feats, frame, model.adapter, 0)] * 2
        outputs = model.ssga_head(frame, neighbours, model.adapter)
        for out in outputs:  # untrained stages keep C_0 and B_0
            assert torch.equal(out['logits'], frame.logits)
            torch.testing.assert_close(out['boxes'], frame.boxes, atol=1e-3, rtol=1e-5)
        if name == 'cascade_rcnn':  # class-agnostic boxes: also the final detections
            result = model.adapter.predict(outputs[-1]['logits'], outputs[-1]['boxes'],
                                           outputs[-1]['deltas'], frame, [frame_sample(0)])[0]
            assert_same_instances(result, base, exact=False)


@pytest.mark.parametrize('name', FAMILY)
def test_base_head_local_features_are_the_base_embedding_of_the_neighbour_rois(name):
    """local_features='base_head': the neighbour RoIs are embedded exactly as the base embeds
    its own objects (dE_0 of the frame's rois), and the stage's gradients stop there."""
    model = build(name, num_stages=1, local_features='base_head')
    adapter = model.adapter
    with torch.no_grad():
        feats = adapter.extract_feat(torch.randn(1, 3, H, W))
        frame, _ = adapter.frame_objects(feats, [frame_sample(0)])
        rois = torch.cat([frame.state['rois'].new_zeros(frame.state['rois'].shape[1], 1),
                          frame.state['rois'][0]], 1)
        embedded = adapter.embed_rois(adapter.roi_features(feats, rois))
    torch.testing.assert_close(embedded, frame.embeds[0])
    assert model.ssga_head.stages[0].local_proj[0].in_features == adapter.embed_dims


def two_frames(adapter):
    """Features and base objects of a current frame and of its neighbour (random images)."""
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        feats = adapter.extract_feat(torch.randn(1, 3, H, W, generator=gen))
        nb_feats = adapter.extract_feat(torch.randn(1, 3, H, W, generator=gen))
        frame, _ = adapter.frame_objects(feats, [frame_sample(1)])
        neighbour, _ = adapter.frame_objects(nb_feats, [frame_sample(0)])
    return feats, nb_feats, frame, neighbour


@pytest.mark.parametrize('name', FAMILY)
def test_neighbour_embeds_are_the_base_embeddings_of_the_matched_neighbour_boxes(name):
    """local_features='neighbour_embeds': each current box reads the base head's embedding
    of the neighbour box B_0 that overlaps it best — the vector 'base_head' computes for a
    matched RoI, here computed once, when the neighbour is remembered — or its own dE_0
    where no neighbour box reaches the IoU threshold."""
    model = build(name, num_stages=1, match_iou_thr=0.6, **NEIGHBOUR_EMBEDS)
    adapter, head = model.adapter, model.ssga_head
    feats, nb_feats, frame, neighbour = two_frames(adapter)
    with torch.no_grad():
        kept = head.remember(nb_feats, neighbour, adapter)
        local = head.matched_embeds(frame.boxes_xyxy, kept, frame.embeds)
        nb_boxes = neighbour.boxes_xyxy[0]
        best_iou, best = bbox_overlaps(frame.boxes_xyxy[0], nb_boxes).max(1)
        matched = best_iou >= 0.6
        assert matched.any() and not matched.all()  # both cases occur
        rois = torch.cat([nb_boxes.new_zeros(len(nb_boxes), 1), nb_boxes[best]], 1)
        embedded = adapter.embed_rois(adapter.roi_features(nb_feats, rois))
    assert kept.feats == ()  # the memory keeps no feature map
    torch.testing.assert_close(local[matched], embedded[matched])
    assert torch.equal(local[~matched], frame.embeds[0][~matched])


def test_confident_matches_only_reads_the_neighbour_where_it_scored_at_least_as_high():
    """confident_matches_only: the memory keeps each box's base score beside it (a proposal's
    and its re-embedded B_0's alike), and a current object reads its matched neighbour's
    embedding only where that score is at least its own base score, else its own dE_0."""
    k = 3
    model = build('faster_rcnn', num_stages=1, match_iou_thr=0.3, confident_matches_only=True,
                  adapter=dict(memory_boxes='proposals_and_best', reembed_objects=k),
                  **NEIGHBOUR_EMBEDS)
    adapter, head = model.adapter, model.ssga_head
    _, nb_feats, frame, neighbour = two_frames(adapter)
    with torch.no_grad():
        kept = head.remember(nb_feats, neighbour, adapter)
        best = neighbour.scores[0].topk(k).indices
        assert torch.equal(kept.scores[0], torch.cat([neighbour.scores[0],
                                                      neighbour.scores[0, best]]))
        # the current frame's own objects as its neighbour, scored half as high: they all
        # match themselves, and none scores as high as the current object any more
        itself = head.remember(frame.feats, frame, adapter)
        local = head.matched_embeds(frame.boxes_xyxy, itself, frame.embeds, frame.scores)
        head.confident_matches_only = False
        plain = head.matched_embeds(frame.boxes_xyxy, itself, frame.embeds)
        head.confident_matches_only = True
        itself.scores = itself.scores / 2
        lowered = head.matched_embeds(frame.boxes_xyxy, itself, frame.embeds, frame.scores)
    n = frame.boxes_xyxy.shape[1]
    assert torch.equal(local, plain)  # every object is its own match, at its own score
    assert not torch.equal(plain, frame.embeds[0])  # matched B_0 embeddings, not dE_0
    assert torch.equal(lowered, frame.embeds[0])
    assert local.shape == (n, adapter.embed_dims)
    with pytest.raises(ValueError, match='both are needed'):
        head.matched_embeds(frame.boxes_xyxy, itself, frame.embeds)
    with pytest.raises(ValueError, match='roi_source'):
        build('faster_rcnn', confident_matches_only=True, roi_source='glimpse')


def test_memory_keeps_the_best_scoring_objects_with_their_box_embeddings():
    """memory_objects=K: remember keeps a frame's K best-scoring boxes B_0 and exactly the
    embeddings the whole frame's would give them; stages match against those only."""
    full = build('faster_rcnn', num_stages=1, **NEIGHBOUR_EMBEDS)
    model = build('faster_rcnn', num_stages=1, memory_objects=5, **NEIGHBOUR_EMBEDS)
    adapter = model.adapter
    with torch.no_grad():
        feats = adapter.extract_feat(torch.randn(1, 3, H, W))
        frame, _ = adapter.frame_objects(feats, [frame_sample(0)])
        assert frame.boxes.shape[1] > 5
        kept = model.ssga_head.remember(feats, frame, adapter)
        every = full.ssga_head.remember(feats, frame, full.adapter)
    best = frame.scores[0].argsort(descending=True)[:5]
    assert kept.boxes_xyxy.shape == (1, 5, 4) and kept.embeds.shape == (1, 5, adapter.embed_dims)
    assert torch.equal(kept.boxes_xyxy[0], frame.boxes_xyxy[0, best])
    torch.testing.assert_close(kept.embeds[0], every.embeds[0, best], atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match='memory_objects'):
        build('faster_rcnn', memory_objects=0, **NEIGHBOUR_EMBEDS)


def test_memory_embeddings_sample_the_boxes_at_the_reembedding_sampling_ratio():
    """adapter reembed_sampling_ratio=r: the memory's B_0 embeddings are the box head's
    on RoIAlign features with r x r samples per bin (the base's extractor otherwise, whose
    mmdet default 0 samples ceil(bin size) per axis, several times more on large boxes)."""
    model = build('faster_rcnn', num_stages=1, adapter=dict(reembed_sampling_ratio=1),
                  **NEIGHBOUR_EMBEDS)
    default = build('faster_rcnn', num_stages=1, **NEIGHBOUR_EMBEDS)
    adapter = model.adapter
    extractor_cfg = copy.deepcopy(
        tiny_detector_cfg('faster_rcnn')['roi_head']['bbox_roi_extractor'])
    assert extractor_cfg['roi_layer']['sampling_ratio'] == 0
    extractor_cfg['roi_layer']['sampling_ratio'] = 1
    one_sample = MODELS.build(extractor_cfg)
    with torch.no_grad():
        feats = adapter.extract_feat(torch.randn(1, 3, H, W))
        frame, _ = adapter.frame_objects(feats, [frame_sample(0)])
        rois = torch.cat([frame.boxes_xyxy.new_zeros(frame.boxes_xyxy.shape[1], 1),
                          frame.boxes_xyxy[0]], 1)
        expected = adapter.embed_rois(one_sample(feats[:4], rois))
        own = default.adapter.embed_rois(default.adapter.roi_features(feats, rois))
        got = adapter.memory_entry(frame, embeds=True)[1][0]
        torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(default.adapter.memory_entry(frame, embeds=True)[1][0], own,
                                   atol=1e-5, rtol=1e-5)
        assert not torch.allclose(got, own, atol=1e-3)


def test_proposal_memory_keeps_the_proposals_and_their_base_embeddings():
    """adapter memory_boxes='proposals': a frame leaves its N proposals and dE_0, the
    embeddings the base head computed from them (no second box-head pass); a later box
    reads the dE_0 of the neighbour proposal it overlaps best, the vector the box head gives
    that proposal as an RoI. Re-embedding options are refused with it."""
    model = build('faster_rcnn', num_stages=1, match_iou_thr=0.6,
                  adapter=dict(memory_boxes='proposals'), **NEIGHBOUR_EMBEDS)
    adapter, head = model.adapter, model.ssga_head
    feats, nb_feats, frame, neighbour = two_frames(adapter)
    with torch.no_grad():
        kept = head.remember(nb_feats, neighbour, adapter)
        proposals = neighbour.state['rois'][0]
        assert not torch.equal(proposals, neighbour.boxes_xyxy[0])  # B_0 is regressed
        assert torch.equal(kept.boxes_xyxy[0], proposals)
        assert torch.equal(kept.embeds, neighbour.embeds)
        local = head.matched_embeds(frame.boxes_xyxy, kept, frame.embeds)
        best_iou, best = bbox_overlaps(frame.boxes_xyxy[0], proposals).max(1)
        matched = best_iou >= 0.6
        assert matched.any() and not matched.all()
        rois = torch.cat([proposals.new_zeros(len(proposals), 1), proposals[best]], 1)
        embedded = adapter.embed_rois(adapter.roi_features(nb_feats, rois))
    torch.testing.assert_close(local[matched], embedded[matched], atol=1e-5, rtol=1e-5)
    assert torch.equal(local[~matched], frame.embeds[0][~matched])
    with pytest.raises(ValueError, match='memory_boxes'):
        build('faster_rcnn', adapter=dict(memory_boxes='final'), **NEIGHBOUR_EMBEDS)
    with pytest.raises(ValueError, match='reembed_sampling_ratio'):
        build('faster_rcnn', adapter=dict(memory_boxes='proposals', reembed_sampling_ratio=2),
              **NEIGHBOUR_EMBEDS)


def test_proposals_and_best_memory_adds_the_best_objects_regressed_boxes():
    """adapter memory_boxes='proposals_and_best', reembed_objects=K: a frame leaves its N
    proposals with their dE_0 and after them the B_0 of its K best-scoring objects, each
    embedded by the box head on that box; with the head's memory_objects the kept objects'
    proposals stay, the K best B_0 still follow. K goes with this memory only."""
    k = 3
    model = build('faster_rcnn', num_stages=1, adapter=dict(
        memory_boxes='proposals_and_best', reembed_objects=k, reembed_sampling_ratio=2),
        **NEIGHBOUR_EMBEDS)
    regressed = build('faster_rcnn', num_stages=1, adapter=dict(reembed_sampling_ratio=2),
                      **NEIGHBOUR_EMBEDS)
    adapter, head = model.adapter, model.ssga_head
    _, nb_feats, _, neighbour = two_frames(adapter)
    with torch.no_grad():
        kept = head.remember(nb_feats, neighbour, adapter)
        n = neighbour.boxes_xyxy.shape[1]
        best = neighbour.scores[0].argsort(descending=True)[:k]
        assert kept.boxes_xyxy.shape == (1, n + k, 4)
        assert torch.equal(kept.boxes_xyxy[0, :n], neighbour.state['rois'][0])
        assert torch.equal(kept.boxes_xyxy[0, n:], neighbour.boxes_xyxy[0, best])
        assert torch.equal(kept.embeds[0, :n], neighbour.embeds[0])
        all_regressed = regressed.adapter.memory_entry(neighbour, embeds=True)[1][0]
        torch.testing.assert_close(kept.embeds[0, n:], all_regressed[best],
                                   atol=1e-5, rtol=1e-5)
        head.memory_objects = 4
        kept = head.remember(nb_feats, neighbour, adapter)
        top = neighbour.scores[0].topk(4).indices
        assert torch.equal(kept.boxes_xyxy[0, :4], neighbour.state['rois'][0, top])
        assert torch.equal(kept.boxes_xyxy[0, 4:], neighbour.boxes_xyxy[0, best])
        assert kept.embeds.shape[1] == 4 + k
    for adapter_cfg in (dict(memory_boxes='proposals_and_best'),
                        dict(memory_boxes='regressed', reembed_objects=k),
                        dict(memory_boxes='proposals_and_best', reembed_objects=0)):
        with pytest.raises(ValueError, match='reembed_objects'):
            build('faster_rcnn', adapter=adapter_cfg, **NEIGHBOUR_EMBEDS)


@pytest.mark.parametrize('local_features', ['roi_conv', 'neighbour_embeds'])
def test_ssgas_part_of_a_test_frame_runs_in_inference_mode_its_detections_stay_editable(
        local_features):
    """Without gradients (mmengine's test loop) what SSGA makes of a frame, the memory
    entry's tables or embeddings and the stages' outputs, is made under inference_mode, the
    base's objects are not; the detections a frame reports are ordinary tensors (hooks and
    users edit them in place); with gradients on nothing is made under it, nor written over
    an entry made under it; and training goes on after a test pass whose entries are still
    in the memory, one of them waiting to be written over."""
    model = build('faster_rcnn', num_stages=2, **LOCAL_FEATURES[local_features])
    perturb_stages(model)
    model.eval()
    model.ssga_head.delta = 1.0
    images = torch.randn(1, 5, 3, H, W)
    with torch.no_grad():
        out = model.predict(images[:, :4], [clip(4)])[0]  # 4 frames, 2 kept: 2 dropped
        for sample in out:
            sample.pred_instances.bboxes.add_(1.0)  # refused on an inference tensor
            sample.pred_instances.scores.mul_(1.0)
        # what remember computes: the pixel table the stages sample, or the boxes' embeddings
        entries = [entry for _, entry in model.memory.frames] + [model._recycled]
        made = [t for e in entries for t in (*e.feats, e.embeds) if t is not None]
        assert len(made) >= 3 and all(t.is_inference() for t in made)
        frame, current, outputs = model.refine_frame(
            images[0, 4:], frame_sample(4, img_id=104, with_gt=False), 4, delta=1.0)
    assert len(outputs) == 2 and not frame.logits.is_inference()
    assert all(o[k].is_inference() for o in outputs for k in ('logits', 'boxes', 'embeds'))

    model.train()
    losses = model.loss(torch.randn(2, 3, 3, H, W), [train_sample(5, [3, 4]),
                                                     train_sample(7, [7, 6])])
    model.parse_losses(losses)[0].backward()
    model.eval()
    with torch.no_grad():
        model.predict(images[:, :4], [clip(4)])
    assert model._recycled is not None  # an entry made in inference mode
    frame, _, outputs = model.refine_frame(  # with gradients: ordinary tensors that carry them
        images[0, 4:], frame_sample(5, img_id=105, with_gt=False), 5, delta=1.0)
    assert outputs and not any(o['logits'].is_inference() for o in outputs)
    assert all(o['logits'].requires_grad for o in outputs)


@pytest.mark.parametrize('memory_boxes', ['regressed', 'proposals', 'proposals_and_best'])
@pytest.mark.parametrize('memory_objects,confident', [(None, False), (5, False), (None, True)])
def test_neighbour_embeds_train_and_predict_online(memory_objects, confident, memory_boxes):
    adapter = dict(memory_boxes=memory_boxes)
    if memory_boxes == 'proposals_and_best':
        adapter['reembed_objects'] = 4
    model = build('faster_rcnn', memory_objects=memory_objects, adapter=adapter,
                  confident_matches_only=confident, **NEIGHBOUR_EMBEDS)
    model.train()
    tracks = [train_sample(5, [3, 4]), train_sample(7, [7, 6])]
    losses = model.loss(torch.randn(2, 3, 3, H, W), tracks)
    total, _ = model.parse_losses(losses)
    total.backward()
    assert any(n.startswith('ssga_head.stages.1.local_proj') and p.grad is not None
               for n, p in model.named_parameters())
    perturb_stages(model)
    model.eval()
    model.ssga_head.delta = 1.0
    with torch.no_grad():
        out = model.predict(torch.randn(1, 3, 3, H, W), [clip(3)])[0]
    assert [s.metainfo['stages_used'] for s in out] == [2, 2, 2]


@pytest.mark.parametrize('name', FAMILY)
def test_top_k_objects_predict_the_base_detector_on_those_proposals(name):
    model = build(name)
    model.eval()
    adapter = TwoStageAdapter(model.detector, num_objects=10)
    image, sample = torch.randn(1, 3, H, W), frame_sample(0)
    with torch.no_grad():
        feats = adapter.extract_feat(image)
        proposals = model.detector.rpn_head.predict(feats, [sample], rescale=False)
        assert len(proposals[0]) > 10
        base = model.detector.roi_head.predict(feats, [proposals[0][:10]], [sample])[0]
        frame, _ = adapter.frame_objects(feats, [sample])
        assert frame.embeds.shape == (1, 10, adapter.embed_dims)
        result = adapter.predict(frame.logits, frame.boxes, None, frame, [sample])[0]
    assert_same_instances(result, base)


@pytest.mark.parametrize('stage_targets', ['rois', 'stage_input'])
@pytest.mark.parametrize('name', FAMILY)
def test_stage_targets_are_aligned_with_the_objects(name, stage_targets):
    """Logits and deltas equal to each object's own targets give ~zero loss and 100% acc:
    labels from the boxes ``stage_targets`` names, box targets encoded against B_{i-1}."""
    model = build(name)
    model.eval()
    adapter = model.adapter
    adapter.stage_targets = stage_targets
    samples = [frame_sample(0), frame_sample(1)]
    with torch.no_grad():
        frame = adapter.objects(adapter.extract_feat(torch.randn(2, 3, H, W)),
                                [GT_BOXES.repeat(20, 1) + torch.rand(40, 4) * 6 - 3,
                                 GT_BOXES[:1] + torch.rand(7, 4)], [s.metainfo for s in samples])
    assert frame.state['valid'].sum(1).tolist() == [40, 7]  # the second image is padded
    prev = frame.boxes
    labelled = frame.state['rois'] if stage_targets == 'rois' else prev
    assert not torch.equal(labelled, prev) or stage_targets == 'stage_input'
    boxes = adapter.refine(prev, torch.zeros_like(prev), 1.0, frame)
    labels, deltas = [], []
    for b, s in enumerate(samples):  # what the assigner gives every labelled object
        assigned = adapter._assigner.assign(InstanceData(priors=labelled[b]), s.gt_instances)
        gt = s.gt_instances.bboxes[(assigned.gt_inds - 1).clamp(min=0)]
        labels.append(torch.where(assigned.gt_inds > 0, assigned.labels, 3))
        deltas.append(adapter.head.bbox_coder.encode(prev[b], gt))
    labels, deltas = torch.stack(labels), torch.stack(deltas)
    logits = torch.nn.functional.one_hot(labels, 4).float() * 50
    stage = dict(logits=logits, boxes=boxes, deltas=deltas, prev_boxes=prev)
    losses = adapter.stage_loss(stage, frame, samples)
    assert float(losses['acc']) == 100.0
    assert float(losses['loss_cls']) < 1e-6 and float(losses['loss_bbox']) < 1e-5
    wrong = adapter.stage_loss(dict(stage, deltas=deltas + 0.5), frame, samples)
    assert float(wrong['loss_bbox']) > 0.1


def test_stage_iou_thrs_label_each_stage_at_its_own_threshold():
    """stage_iou_thrs=(0.5, 0.7): boxes at IoU 0.6 with a GT box are that GT's class for
    stage 1 and background for stage 2 (Cascade R-CNN's rising thresholds); one threshold
    per stage is required."""
    model = build('faster_rcnn', num_stages=2, adapter=dict(stage_iou_thrs=(0.5, 0.7)))
    model.eval()
    adapter = model.adapter
    sample = frame_sample(0)
    shifted = GT_BOXES[:1] + torch.tensor([5., 0., 5., 0.])  # IoU 0.6 with GT box 0
    assert abs(float(bbox_overlaps(shifted, GT_BOXES[:1])) - 0.6) < 1e-6
    with torch.no_grad():
        frame = adapter.objects(adapter.extract_feat(torch.randn(1, 3, H, W)),
                                [shifted.repeat(10, 1)], [sample.metainfo])
    prev = frame.boxes
    as_gt_class = torch.nn.functional.one_hot(torch.ones(1, 10, dtype=torch.long), 4) * 50.
    stage = dict(logits=as_gt_class, boxes=prev, deltas=torch.zeros_like(prev),
                 prev_boxes=prev)
    assert float(adapter.stage_loss(stage, frame, [sample], 0)['acc']) == 100.0
    assert float(adapter.stage_loss(stage, frame, [sample], 1)['acc']) == 0.0
    with pytest.raises(ValueError, match='one threshold per stage'):
        build('faster_rcnn', num_stages=2, adapter=dict(stage_iou_thrs=(0.5, 0.6, 0.7)))
    with pytest.raises(ValueError, match='must lie in'):
        build('faster_rcnn', num_stages=1, adapter=dict(stage_iou_thrs=(1.5,)))


@pytest.mark.parametrize('name', FAMILY)
def test_online_predict_over_a_clip_and_dynamic_stop(name):
    model = build(name, num_stages=3)
    perturb_stages(model)
    model.eval()
    images = torch.randn(1, 4, 3, H, W)
    with torch.no_grad():
        model.ssga_head.delta = 1.0  # never agree: every stage
        out = model.predict(images, [clip(4)])[0]
        assert [s.metainfo['stages_used'] for s in out] == [3, 3, 3, 3]
        for sample in out:
            inst = sample.pred_instances
            assert inst.bboxes.shape[1] == 4 and len(inst.scores) == len(inst.labels)
            assert torch.isfinite(inst.bboxes).all()
            assert (inst.bboxes[:, 2:] <= torch.tensor([W, H])).all()
        model.ssga_head.delta = -1.0  # always agree: one stage
        out = model.predict(images, [clip(4, video_id=2)])[0]
        assert [s.metainfo['stages_used'] for s in out] == [1, 1, 1, 1]


def test_mean_scores_report_the_average_of_the_base_and_stage_logits():
    """test_cfg.scores='mean' (Cascade R-CNN's test-time average): a frame reports the last
    stage's boxes classified by the mean of the base's and every stage's logits; 'last'
    (the paper's) the last stage's logits; the same boxes either way."""
    model = build('faster_rcnn', num_stages=2, test_cfg=dict(delta=1.0, scores='mean'))
    perturb_stages(model)
    model.eval()
    images = torch.randn(1, 3, 3, H, W)
    with torch.no_grad():
        model.predict(images[:, :2], [clip(2)])  # frames 0 and 1 enter the memory
        sample = frame_sample(2, img_id=102, with_gt=False)
        frame, _, outputs = model.refine_frame(images[0, 2:], sample, 2, delta=1.0)
        assert len(outputs) == 2
        expected = {}
        for scores, logits in (('mean', (frame.logits + outputs[0]['logits']
                                         + outputs[1]['logits']) / 3),
                               ('last', outputs[1]['logits'])):
            expected[scores] = model.adapter.predict(
                logits, outputs[1]['boxes'], outputs[1]['deltas'], frame, [sample], True)[0]
        got = {}
        for scores in ('mean', 'last'):
            model.ssga_head.test_scores = scores
            got[scores] = model.detect_frame(images[0, 2:], sample, 2, True)[0]
    for scores in ('mean', 'last'):
        assert_same_instances(got[scores], expected[scores], exact=False)
    mean, last = got['mean'].scores, got['last'].scores
    assert mean.shape != last.shape or not torch.allclose(mean, last)
    with pytest.raises(ValueError, match='scores must be one of'):
        build('faster_rcnn', test_cfg=dict(scores='max'))


def test_temperature_divides_the_reported_stage_logits_and_nothing_else():
    """test_cfg.temperature T: a frame whose stages ran reports the last stage's logits / T
    (softer class probabilities, the same boxes, the same stages run); with no stage
    (max_stages=0) a frame reports the base's logits, the base detector's result."""
    model = build('faster_rcnn', num_stages=2, test_cfg=dict(delta=0.5, temperature=2.0))
    perturb_stages(model, scale=0.02)
    model.eval()
    images = torch.randn(1, 3, 3, H, W)
    with torch.no_grad():
        model.ssga_head.max_stages = 0
        first = frame_sample(0, img_id=100, with_gt=False)
        frame, _, outputs = model.refine_frame(images[0, :1], first, 0, delta=0.5)
        assert outputs == [] and model.ssga_head.final_logits(frame, outputs) is frame.logits
        model.ssga_head.max_stages = None
        model.predict(images[:, :2], [clip(2)])  # frames 0 and 1 enter the memory
        sample = frame_sample(2, img_id=102, with_gt=False)
        frame, _, outputs = model.refine_frame(images[0, 2:], sample, 2, delta=0.5)
        assert outputs
        last = outputs[-1]
        torch.testing.assert_close(model.ssga_head.final_logits(frame, outputs),
                                   last['logits'] / 2.0)
        expected = model.adapter.predict(last['logits'] / 2.0, last['boxes'], last['deltas'],
                                         frame, [sample], True)[0]
        got, _, info = model.detect_frame(images[0, 2:], sample, 2, True)
        model.ssga_head.temperature = 1.0
        plain, _, plain_info = model.detect_frame(images[0, 2:], sample, 2, True)
    assert_same_instances(got, expected, exact=False)
    assert info == plain_info  # the stop reads the stages' own probabilities
    assert got.scores.max() < plain.scores.max()  # softer
    for bad in (0.0, -1.0):
        with pytest.raises(ValueError, match='temperature must be > 0'):
            build('faster_rcnn', test_cfg=dict(temperature=bad))


def test_unsupported_settings_are_refused():
    model = build('faster_rcnn')
    frame, _ = model.adapter.frame_objects(
        model.adapter.extract_feat(torch.randn(1, 3, H, W)), [frame_sample(0)])
    with pytest.raises(ValueError, match='alpha'):
        model.adapter.refine(frame.boxes, torch.zeros_like(frame.boxes), 0.5, frame)
    with pytest.raises(ValueError, match="stage_targets must be one of .*'proposals'"):
        TwoStageAdapter(model.detector, stage_targets='proposals')
    head = MODELS.build(dict(type='ConvFCBBoxHead', num_shared_fcs=1, num_reg_fcs=1,
                             in_channels=8, fc_out_channels=16, roi_feat_size=2, num_classes=3))
    with pytest.raises(ValueError, match='shared-FC'):
        check_bbox_head(head)
    head = MODELS.build(dict(type='Shared2FCBBoxHead', in_channels=8, fc_out_channels=16,
                             roi_feat_size=2, num_classes=3,
                             loss_cls=dict(type='CrossEntropyLoss', use_sigmoid=True)))
    with pytest.raises(ValueError, match='softmax'):
        check_bbox_head(head)
