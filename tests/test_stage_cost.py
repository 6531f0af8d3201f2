"""The SSGA stage computed the cheap way gives what the plain formulation gives: RoIAlign as a
weighted gather (against mmdet's extractor with mmcv's op) over levels copied channel-last as
2-D transposes, the S x S grouped conv as a batched matmul (against nn.Conv2d), the neighbour
match's IoU and row picking (against mmdet's bbox_overlaps and torch.gather), the batched box
decoding and regression of the base boxes B_0 (against the coder's own and the head's
regress_by_class), the cached stop criterion (against recomputing every
stage's outputs); padded objects change nothing for the others, glimpses stay in the image, and the
benchmark's breakdown names every part."""
import copy
import json
import sys
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from mmdet.registry import MODELS, TASK_UTILS
from mmdet.structures import DetDataSample
from mmdet.structures.bbox import bbox_overlaps

import ssga_mmdet  # noqa: F401
from ssga_mmdet.models.ssga.global_local_stage import (GlobalLocalStage, RoIProjection,
                                                       cross_attention, profiled)
from ssga_mmdet.models.ssga.stepwise_gla_head import pairwise_iou
from ssga_mmdet.models.video.adapters.two_stage import TwoStageAdapter, decode_xywh_deltas
from ssga_mmdet.models.video import roi_sampler
from ssga_mmdet.models.video.frame_objects import take_rows
from ssga_mmdet.models.video.roi_sampler import (GatherRoIAlign, channel_last_copy,
                                                 one_pixel_table, pixel_table, shared_table)

sys.path.insert(0, str(Path(__file__).parent))
from tiny_models import tiny_detector_cfg  # noqa: E402
from tool_loading import load_tool  # noqa: E402

H = W = 64


def extractor(strides=(4, 8, 16, 32), aligned=True, sampling_ratio=2, out_size=7):
    return MODELS.build(dict(
        type='SingleRoIExtractor', out_channels=16, featmap_strides=list(strides),
        roi_layer=dict(type='RoIAlign', output_size=out_size, sampling_ratio=sampling_ratio,
                       aligned=aligned)))


def random_rois(num, batch, size, gen):
    """Boxes of every scale, some beyond the image, some tiny, in ``batch`` images."""
    centre = torch.rand(num, 2, generator=gen) * size * 1.4 - 0.2 * size
    wh = torch.exp(torch.rand(num, 2, generator=gen) * 6) * size / 100
    wh[:3] = torch.tensor([0.0, 0.5, 2 * size])[:, None]  # empty, sub-pixel, huge
    boxes = torch.cat([centre - wh / 2, centre + wh / 2], 1)
    return torch.cat([torch.randint(0, batch, (num, 1), generator=gen).float(), boxes], 1)


@pytest.mark.parametrize('aligned', [True, False])
@pytest.mark.parametrize('strides', [(4, 8, 16, 32), (16, )])
@pytest.mark.parametrize('sampling_ratio,out_size', [(2, 7), (1, 5), (0, 7)])
def test_gather_roi_align_equals_mmcv_roi_align(aligned, strides, sampling_ratio, out_size):
    gen = torch.Generator().manual_seed(0)
    reference = extractor(strides, aligned, sampling_ratio, out_size)
    feats = [torch.randn(2, 16, 96 // s, 128 // s, generator=gen) for s in strides]
    rois = random_rois(200, 2, 110, gen)
    expected = reference(feats, rois)
    gather = GatherRoIAlign(reference)
    stored = one_pixel_table(feats)  # what remember keeps: same shapes and values
    assert all(torch.equal(a, b) for a, b in zip(stored, feats))
    assert pixel_table(stored).data_ptr() == stored[0].data_ptr()  # read without a copy
    for layout in (feats, [f.contiguous(memory_format=torch.channels_last) for f in feats],
                   stored):
        got = gather(layout, rois)
        assert got.shape == expected.shape
        torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    assert gather(feats, rois[:0]).shape == (0, 16, out_size, out_size)


@pytest.mark.parametrize('sampling_ratio', [2, 0])
def test_gather_roi_extractor_has_mmdets_features_and_feature_gradients(sampling_ratio):
    gen = torch.Generator().manual_seed(1)
    strides = (4, 8, 16, 32)
    reference = extractor(strides, sampling_ratio=sampling_ratio)
    cfg = dict(type='GatherRoIExtractor', out_channels=16, featmap_strides=list(strides),
               roi_layer=dict(type='RoIAlign', output_size=7, sampling_ratio=sampling_ratio))
    gather = MODELS.build(cfg)  # registered in mmdet's MODELS: a config switches to it
    assert not list(gather.parameters())  # nothing to load: checkpoints are the same
    feats = [torch.randn(2, 16, 96 // s, 128 // s, generator=gen) for s in strides]
    rois = random_rois(150, 2, 110, gen)
    upstream = torch.randn(150, 16, 7, 7, generator=gen)
    outputs, grads = [], []
    for module in (reference, gather):
        leaves = [f.clone().requires_grad_() for f in feats]
        out = module(tuple(leaves), rois)
        (out * upstream).sum().backward()
        outputs.append(out.detach())
        grads.append([leaf.grad for leaf in leaves])
    torch.testing.assert_close(outputs[1], outputs[0], atol=1e-5, rtol=1e-5)
    assert sum(g.abs().sum() for g in grads[0]) > 0
    for got, expected in zip(grads[1], grads[0]):
        torch.testing.assert_close(got, expected, atol=1e-4, rtol=1e-4)
    with torch.no_grad():  # no graph: the plain gather
        torch.testing.assert_close(gather(tuple(feats), rois), outputs[0], atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match='roi_scale_factor'):
        gather(tuple(feats), rois, roi_scale_factor=1.5)


def test_gather_roi_align_samples_as_told_when_given_a_sampling_ratio():
    """An override of the extractor's sampling ratio gives what mmcv gives at that ratio."""
    gen = torch.Generator().manual_seed(2)
    feats = [torch.randn(1, 16, 96 // s, 128 // s, generator=gen) for s in (4, 8, 16, 32)]
    rois = random_rois(100, 1, 110, gen)
    adaptive = extractor(sampling_ratio=0)
    for ratio in (1, 2):
        torch.testing.assert_close(GatherRoIAlign(adaptive, sampling_ratio=ratio)(feats, rois),
                                   extractor(sampling_ratio=ratio)(feats, rois),
                                   atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match='sampling_ratio=-1'):
        GatherRoIAlign(adaptive, sampling_ratio=-1)


def test_gather_roi_align_refuses_what_it_does_not_compute():
    for cfg in (dict(type='RoIAlign', output_size=7, sampling_ratio=-1),
                dict(type='RoIAlign', output_size=7, sampling_ratio=2, pool_mode='max'),
                dict(type='RoIPool', output_size=7)):
        ext = MODELS.build(dict(type='SingleRoIExtractor', out_channels=16,
                                featmap_strides=[8], roi_layer=cfg))
        with pytest.raises(ValueError, match="roi_align='mmcv'"):
            GatherRoIAlign(ext)


@pytest.mark.parametrize('threads', [1, 2])
def test_channel_last_copy_is_the_permuted_levels_with_their_gradients(threads, monkeypatch):
    # passes of 2 tiles of 16 pixels: the 17 x 19 level 10 passes and a 3-pixel rest, the
    # 7 x 9 one two passes (2 tiles, 1) and a 15-pixel rest; the 3 x 5 one ATen's copy
    monkeypatch.setattr(roi_sampler, 'PASS_BYTES', 2 * 16 * 8 * 4)
    monkeypatch.setattr(roi_sampler, 'TILED_BYTES', 64 * 8 * 4)  # all but the 3 x 5 level
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)  # 1: ATen's transposed copy, 2: the tiled one
    try:
        gen = torch.Generator().manual_seed(5)
        feats = [torch.randn(3, 8, h, h + 2, generator=gen, requires_grad=True)
                 for h in (17, 7, 3)]
        expected = torch.cat([f.permute(0, 2, 3, 1).reshape(-1, 8) for f in feats])
        got = channel_last_copy(feats)
        assert got.is_contiguous() and torch.equal(got, expected)
        weights = torch.randn(expected.shape, generator=gen)
        reference = torch.autograd.grad((expected * weights).sum(), feats)
        for a, b in zip(torch.autograd.grad((got * weights).sum(), feats), reference):
            assert torch.equal(a, b)
    finally:
        torch.set_num_threads(previous)


def test_take_rows_is_the_gather_of_each_images_rows():
    gen = torch.Generator().manual_seed(6)
    values = torch.randn(3, 7, 5, generator=gen, requires_grad=True)
    index = torch.randint(0, 7, (3, 4), generator=gen)
    expected = torch.gather(values, 1, index[..., None].expand(-1, -1, 5))
    got = take_rows(values, index)
    assert torch.equal(got, expected)
    assert torch.equal(take_rows(values[:1], index[:1]), expected[:1])
    grad = torch.autograd.grad(got.sum(), values)[0]
    assert torch.equal(grad, torch.autograd.grad(expected.sum(), values)[0])
    assert grad[0].sum(1).tolist() == [5.0 * int((index[0] == i).sum()) for i in range(7)]


def test_pairwise_iou_is_mmdets_bbox_overlaps():
    gen = torch.Generator().manual_seed(7)
    boxes = random_rois(60, 1, 80, gen)[:, 1:].view(2, 30, 4)  # with empty and huge boxes
    others = random_rois(40, 1, 80, gen)[:, 1:].view(2, 20, 4)
    others[0, :3] = boxes[0, :3]  # identical boxes: IoU 1, or 0 where both are empty
    got = pairwise_iou(boxes, others)
    assert got.shape == (2, 30, 20)
    assert torch.equal(got, bbox_overlaps(boxes, others))
    assert got[0, 1, 1] == 1.0 and got[0, 0, 0] == 0.0


@pytest.mark.parametrize('coder', [
    dict(target_stds=[0.1, 0.1, 0.2, 0.2]),
    dict(target_means=[0.1, -0.1, 0.0, 0.2], add_ctr_clamp=True, ctr_clamp=4),
    dict(clip_border=False)])
def test_batched_box_decoding_is_the_coders_own_per_image(coder):
    coder = TASK_UTILS.build(dict(type='DeltaXYWHBBoxCoder', **coder))
    gen = torch.Generator().manual_seed(8)
    boxes = random_rois(40, 1, 60, gen)[:, 1:].view(2, 20, 4)
    deltas = torch.randn(2, 20, 4, generator=gen) * 3  # large enough to reach every clamp
    shapes = [(40, 56), (64, 48)]  # (h, w) of each image
    img_wh = torch.tensor([[[56., 40., 56., 40.]], [[48., 64., 48., 64.]]])
    got = decode_xywh_deltas(coder, boxes, deltas, img_wh)
    for b, shape in enumerate(shapes):
        assert torch.equal(got[b], coder.decode(boxes[b], deltas[b], max_shape=shape))
    if coder.clip_border:
        assert (got[..., 2] <= img_wh[..., 0]).all() and (got[..., 2] == 56).any()
    else:
        assert (got < 0).any()


@pytest.mark.parametrize('class_agnostic', [False, True])
def test_batched_base_boxes_are_the_heads_own_regress_by_class(class_agnostic):
    head = MODELS.build(dict(type='Shared2FCBBoxHead', in_channels=4, fc_out_channels=8,
                             roi_feat_size=2, num_classes=5, reg_class_agnostic=class_agnostic))
    gen = torch.Generator().manual_seed(3)
    n = 30
    rois = random_rois(2 * n, 1, 60, gen)
    rois[:, 0] = torch.arange(2).repeat_interleave(n)
    cls_score = torch.randn(2 * n, 6, generator=gen)
    bbox_pred = torch.randn(2 * n, 4 if class_agnostic else 20, generator=gen) * 2
    metas = [dict(img_shape=(40, 56)), dict(img_shape=(64, 48))]
    img_wh = torch.tensor([[[56., 40., 56., 40.]], [[48., 64., 48., 64.]]])
    got = TwoStageAdapter._regress(head, rois, cls_score, bbox_pred, n, metas, img_wh)
    labels = cls_score[:, :-1].argmax(1)
    for b in range(2):
        rows = slice(b * n, (b + 1) * n)
        expected = head.regress_by_class(rois[rows, 1:], labels[rows], bbox_pred[rows], metas[b])
        assert torch.equal(got[b], expected)


def test_roi_projection_is_the_grouped_conv_with_the_same_parameters():
    torch.manual_seed(0)
    proj = RoIProjection(64, 32, 7, groups=8)
    conv = torch.nn.Conv2d(64, 32, 7, groups=8)
    conv.load_state_dict(proj.state_dict())  # same names and shapes: checkpoints load
    x = torch.randn(30, 64, 7, 7)
    torch.testing.assert_close(proj(x), conv(x), atol=1e-5, rtol=1e-5)
    # channel-last (the gather's RoIs): multiplied in that order by the kernel permuted
    x = x.contiguous(memory_format=torch.channels_last).requires_grad_()
    got, expected = proj(x), conv(x)
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    weights = torch.randn(got.shape)
    for a, b in zip(torch.autograd.grad((got * weights).sum(), [x, proj.weight, proj.bias]),
                    torch.autograd.grad((expected * weights).sum(),
                                        [x, conv.weight, conv.bias])):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)
    bigger = torch.randn(2, 64, 9, 9)  # not S x S: the convolution itself
    torch.testing.assert_close(proj(bigger), conv(bigger))


def test_cross_attention_is_the_modules_own_with_the_same_parameters():
    torch.manual_seed(0)
    attn = torch.nn.MultiheadAttention(64, 8, batch_first=True).eval()
    query, memory = torch.randn(3, 20, 64), torch.randn(3, 30, 64)
    padding = torch.zeros(3, 30, dtype=torch.bool)
    padding[1, 12:] = True  # an image whose last keys only pad the batch
    for mask in (None, padding):
        expected = attn(query, memory, memory, key_padding_mask=mask, need_weights=False)[0]
        torch.testing.assert_close(cross_attention(attn, query, memory, mask), expected)
    # gradients reach the same parameters
    cross_attention(attn, query, memory, padding).sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in attn.parameters())


def test_stage_logits_are_the_base_classifier_plus_the_stage_correction():
    torch.manual_seed(0)
    stage = GlobalLocalStage(32, 16, 8, 3, 4, cls_out_channels=5)
    for p in stage.parameters():  # trained-looking: the correction is not zero
        torch.nn.init.normal_(p, std=0.2)
    base = torch.nn.Linear(32, 5)
    embeds, roi_feats = torch.randn(2, 6, 32), torch.randn(12, 8, 3, 3)
    new_embeds, logits, _ = stage(embeds, stage.project_local(roi_feats), base)
    torch.testing.assert_close(logits, base(new_embeds) + stage.cls(new_embeds))


def build(num_stages=2, **head):
    torch.manual_seed(0)
    head = dict(num_stages=num_stages, glimpse_scales=(3.0, 2.0, 1.5, 1.0)[-num_stages:],
                hidden_dims=64, roi_extractor=dict(
                    type='SingleRoIExtractor', out_channels=256,
                    roi_layer=dict(type='RoIAlign', output_size=7, sampling_ratio=2),
                    featmap_strides=[4, 8, 16, 32]), **head)
    model = MODELS.build(dict(type='SSGAVideoDetector', ssga_head=head,
                              detector=tiny_detector_cfg('faster_rcnn')))
    model.init_weights()
    gen = torch.Generator().manual_seed(1)  # trained-looking stages: nothing is an identity
    with torch.no_grad():
        for p in model.ssga_head.parameters():
            p.add_(torch.randn(p.shape, generator=gen) * 0.1)
    return model.eval()


def sample(img_shape=(H, W)):
    return DetDataSample(metainfo=dict(img_shape=img_shape, ori_shape=img_shape,
                                       scale_factor=(1., 1.), batch_input_shape=(H, W),
                                       pad_shape=(H, W), frame_id=0, video_id=0, img_id=0))


def frame_and_neighbours(model, proposals, metas, num=2):
    gen = torch.Generator().manual_seed(2)
    images = torch.randn(1 + num, 3, H, W, generator=gen)
    with torch.no_grad():
        feats = model.adapter.extract_feat(images)
        frame = model.adapter.objects(tuple(f[:1].repeat(len(proposals), 1, 1, 1)
                                            for f in feats), proposals, metas)
        neighbours = [model.ssga_head.remember(
            tuple(f[1 + i:2 + i].repeat(len(proposals), 1, 1, 1) for f in feats), None, model.adapter)
            for i in range(num)]
    return frame, neighbours


def proposal_sets(gen, counts):
    sets = []
    for c in counts:
        xy = torch.rand(c, 2, generator=gen) * 50
        sets.append(torch.cat([xy, xy + 4 + torch.rand(c, 2, generator=gen) * 30], 1))
    return sets


def test_padded_objects_change_nothing_for_the_valid_ones():
    model = build()
    gen = torch.Generator().manual_seed(3)
    few, many = proposal_sets(gen, (6, 15))
    meta = sample().metainfo
    alone, alone_nb = frame_and_neighbours(model, [few], [meta])
    batch, batch_nb = frame_and_neighbours(model, [many, few], [meta, meta])
    assert batch.state['valid'][1].sum() == 6 and not batch.state['valid'][1, 6:].any()
    # the adapter marks what pads, and says so without a mask when nothing does
    assert torch.equal(batch.state['padding'], ~batch.state['valid'])
    assert alone.state['padding'] is None
    with torch.no_grad():
        ref = model.ssga_head(alone, alone_nb, model.adapter)
        out = model.ssga_head(batch, batch_nb, model.adapter)
        # a padded batch through the stop criterion, weighted ('predictions') or not
        for stop_on in ('scores', 'predictions'):
            model.ssga_head.stop_on = stop_on
            stopped = model.ssga_head(batch, batch_nb, model.adapter, delta=0.5)
            assert 1 <= len(stopped) <= len(batch_nb)
            assert torch.isfinite(stopped[-1]['logits']).all()
    for r, o in zip(ref, out):
        for key in ('embeds', 'logits', 'boxes'):
            torch.testing.assert_close(o[key][1, :6], r[key][0], atol=1e-3, rtol=1e-4)


def test_an_image_without_objects_gives_finite_outputs():
    model = build()
    meta = sample().metainfo
    frame, neighbours = frame_and_neighbours(model, [torch.zeros(0, 4)] * 2, [meta, meta])
    assert not frame.state['valid'].any()
    with torch.no_grad():
        out = model.ssga_head(frame, neighbours, model.adapter)
    assert all(torch.isfinite(o['embeds']).all() for o in out)


def test_glimpses_are_clipped_to_the_image():
    model = build()
    head = model.ssga_head
    gen = torch.Generator().manual_seed(4)
    meta = sample(img_shape=(40, 56)).metainfo  # smaller than the padded input
    frame, neighbours = frame_and_neighbours(model, proposal_sets(gen, (10, )), [meta])
    wh = frame.state['img_wh']  # the image before padding, (B, 1, 4): w, h, w, h
    assert wh.tolist() == [[[56., 40., 56., 40.]]]
    rois = head.neighbour_rois(0, frame.boxes_xyxy, neighbours[0], wh)
    assert (rois[:, 1:] >= 0).all() and (rois[:, [1, 3]] <= 56).all()
    assert (rois[:, [2, 4]] <= 40).all()
    assert (rois[:, 3] - rois[:, 1] > frame.boxes_xyxy[0, :, 2] - frame.boxes_xyxy[0, :, 0]).any()


def test_gather_and_mmcv_roi_align_give_the_same_stages():
    model = build(num_stages=2)
    mmcv_model = copy.deepcopy(model)
    mmcv_model.ssga_head.gather_roi_align = None  # the 'mmcv' path, same weights
    gen = torch.Generator().manual_seed(5)
    meta = sample().metainfo
    frame, neighbours = frame_and_neighbours(model, proposal_sets(gen, (20, )), [meta])
    with torch.no_grad():
        fast = model.ssga_head(frame, neighbours, model.adapter)
        slow = mmcv_model.ssga_head(frame, neighbours, mmcv_model.adapter)
    for a, b in zip(fast, slow):
        torch.testing.assert_close(a['embeds'], b['embeds'], atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(a['boxes'], b['boxes'], atol=1e-3, rtol=1e-4)


def test_a_dropped_frames_table_is_written_over_only_once_no_frame_reads_it():
    """Each pixel table the memory drops becomes the next frame's (no fresh ~50 MB buffer
    a frame at R-50 sizes), and the detections are those of fresh tables, frame by frame,
    across a video boundary."""
    model = build(num_stages=2)  # the memory holds 2 frames
    fresh = copy.deepcopy(model)
    fresh.recycle = lambda entry: None  # every frame's table newly allocated
    gen = torch.Generator().manual_seed(6)
    images = torch.randn(7, 3, H, W, generator=gen)
    tables = []  # frame -> its table's address (each held: no address is freed and reused)
    for t, image in enumerate(images):
        video, frame_id = (0, t) if t < 5 else (1, t - 5)
        metas = []
        for m in (model, fresh):
            data = sample()
            data.set_metainfo(dict(frame_id=frame_id, video_id=video, img_id=t))
            with torch.no_grad():
                metas.append(m.predict_frame(image[None], data))
        got, expected = metas
        assert torch.equal(got.bboxes, expected.bboxes) and torch.equal(got.scores,
                                                                        expected.scores)
        held = [shared_table(entry.feats) for _, entry in model.memory.frames]
        assert len({h.data_ptr() for h in held}) == len(held)  # no two frames share a table
        tables.append(held[-1])
    address = [table.data_ptr() for table in tables]
    # frame 2 dropped frame 0 from the memory, frame 3 writes over frame 0's table, ...
    assert address[3] == address[0] and address[4] == address[1]
    assert len(set(address[:3])) == 3


@pytest.mark.parametrize('local_features', ['roi_conv', 'base_head'])
def test_rois_read_block_by_block_give_the_stages_of_one_read(local_features, monkeypatch):
    """On the CPU the head reads a neighbour's RoIs in blocks of ROI_BLOCK_BYTES of RoI
    features (at most 8 MB: the allocator keeps them); the stages are those of one read."""
    import ssga_mmdet.models.ssga.stepwise_gla_head as head_module
    model = build(num_stages=2, local_features=local_features)
    gen = torch.Generator().manual_seed(9)
    frame, neighbours = frame_and_neighbours(model, proposal_sets(gen, (20, )),
                                             [sample().metainfo])
    reads = []
    extract = model.ssga_head.extract_rois
    monkeypatch.setattr(model.ssga_head, 'extract_rois',
                        lambda feats, rois: reads.append(len(rois)) or extract(feats, rois))
    with torch.no_grad():
        whole = model.ssga_head(frame, neighbours, model.adapter)
        assert reads == [20, 20]  # 20 RoIs of 256 x 7 x 7: one block of 8 MB per stage
        reads.clear()
        per_roi = 256 * 7 * 7 * 4
        monkeypatch.setattr(head_module, 'ROI_BLOCK_BYTES', 6 * per_roi + 1)
        blocks = model.ssga_head(frame, neighbours, model.adapter)
    assert reads == [6, 6, 6, 2] * 2
    for a, b in zip(whole, blocks):  # matrix products of fewer rows: float-level changes
        torch.testing.assert_close(b['embeds'], a['embeds'], atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(b['logits'], a['logits'], atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(b['boxes'], a['boxes'], atol=1e-3, rtol=1e-4)


@pytest.mark.parametrize('stop_on', ['predictions', 'embeds', 'scores'])
def test_cached_stop_criterion_stops_where_recomputing_it_would(stop_on):
    model = build(num_stages=4)
    head, adapter = model.ssga_head, model.adapter
    head.stop_on = stop_on
    gen = torch.Generator().manual_seed(6)
    meta = sample().metainfo
    frame, nb = frame_and_neighbours(model, proposal_sets(gen, (20, )), [meta], num=4)
    with torch.no_grad():
        every = head(frame, nb, adapter)
    # the criterion as first written: every quantity recomputed from the stage outputs
    agreements, embeds, logits = [], frame.embeds, frame.logits
    for out in every:
        if stop_on == 'embeds':
            sim = F.cosine_similarity(out['embeds'], embeds, dim=-1)
        elif stop_on == 'scores':  # the largest change of any class probability, unweighted
            sim = 1 - (adapter.class_probs(out['logits'])
                       - adapter.class_probs(logits)).abs().amax(-1)
        else:
            cos = F.cosine_similarity(adapter.class_probs(out['logits']),
                                      adapter.class_probs(logits), dim=-1)
            sim = cos * bbox_overlaps(adapter.to_xyxy(out['boxes'], frame),
                                      adapter.to_xyxy(out['prev_boxes'], frame),
                                      is_aligned=True)
        scores = torch.maximum(adapter.scores(out['logits']), adapter.scores(logits))
        if stop_on == 'scores':
            scores = torch.ones_like(scores)
        agreements.append(head.agreement(sim, scores))
        embeds, logits = out['embeds'], out['logits']
    values = sorted(set(agreements[:-1]))  # the last stage's is never checked
    # -1.0 and below: under every agreement the criterion can give, so it is not computed
    deltas = ([-1.5, -1.0, values[0] - 0.01] + [(a + b) / 2 for a, b in zip(values, values[1:])]
              + [values[-1] + 0.01, 1.0])
    for delta in deltas:
        expected = next((i + 1 for i, a in enumerate(agreements[:-1]) if a > delta), 4)
        with torch.no_grad():
            got = head(frame, nb, adapter, delta=delta)
        assert len(got) == expected, (delta, agreements)
        torch.testing.assert_close(got[-1]['logits'], every[expected - 1]['logits'])


def test_lean_stage_starts_as_the_identity_and_is_smaller():
    """sigma in the hidden width and a linear N_box: an untrained stage still returns the
    base prediction, with a third of sigma's and a sixtieth of N_box's weights at D = 1024."""
    torch.manual_seed(0)
    wide = dict(embed_dims=1024, hidden_dims=256, feat_channels=256, roi_size=7, num_heads=8,
                cls_out_channels=31)
    plain = GlobalLocalStage(**wide)
    lean = GlobalLocalStage(**wide, sigma_in_hidden=True, linear_reg=True)
    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    assert count(lean.ffn) * 3 < count(plain.ffn)
    assert count(lean.reg) == 1024 * 4 + 4 and count(plain.reg) == 1024 * 256 + 256 + 256 * 4 + 4
    embeds = torch.randn(1, 5, 1024)
    classifier = torch.nn.Linear(1024, 31)
    x, logits, deltas = lean(embeds, lean.project_local(torch.randn(5, 256, 7, 7)), classifier)
    torch.testing.assert_close(x, embeds)
    torch.testing.assert_close(logits, classifier(embeds))
    assert deltas.shape == (1, 5, 4) and not deltas.any()


SSGA_CFG = 'configs/ssga/ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py'


def test_benchmark_breakdown_names_every_part_and_both_bases(capsys, tmp_path):
    tool = load_tool('tools/analysis_tools/benchmark.py')
    tool.main([SSGA_CFG, '--synthetic', '64x96', '--num-frames', '2', '--warmup', '1',
               '--deltas', '1.0', '-1.0', '--breakdown', '--cfg-options',
               'model.adapter.num_objects=30', '--out-json', str(tmp_path / 'b.json')])
    out = capsys.readouterr().out
    lines = out.splitlines()
    device = next(line for line in lines if line.startswith('device: '))[8:]
    assert 'CPU' in device
    assert any(line.startswith('memory: ') and 'MB per stored frame' in line for line in lines)
    assert any(line.startswith('base FasterRCNN: ') and '(100 proposals' in line
               for line in lines)
    assert any(line.startswith('base FasterRCNN at 30 proposals') for line in lines)
    every = next(line for line in lines if line.startswith('SSGA delta=1: '))
    assert 'mean stages 4.00 of 4' in every and 'the matched base' in every
    first = next(line for line in lines if line.startswith('SSGA delta=-1: '))
    assert 'mean stages 1.00 of 4' in first  # each delta runs with its own memory
    table = out[out.index('parts against the matched base'):]
    for part in tool.PARTS:
        assert f'| {part[1]} | ' in table
    assert '| stage total | ' in table and f'on {device}' in table

    def row(label):  # the all-stages ms, ops and MFLOP per frame of the first table's row
        line = next(line for line in table.splitlines() if line.startswith(f'| {label} |'))
        cells = line.split('|')
        return float(cells[-6]), float(cells[-4]), float(cells[-3])
    # the head labels its parts only while a profiler records: they must reach the trace
    assert row('stage total')[0] > 0 and row('remember (memory entry)')[0] > 0
    own = row("SSGA's own work: head + remember")
    head, remember = row('head (stages + stop)'), row('remember (memory entry)')
    assert abs(own[0] - head[0] - remember[0]) <= 0.011
    # operators: every part of a stage dispatches some; the parts and the unlabelled rest
    # add up to the stages, the stages fit in the head, and the base's frame has its own
    parts = [row(label)[1] for _, label in tool.PARTS if label != 'RoI extraction'
             and label != 'stop criterion']  # no RoI-reading features; delta 1 never stops
    assert all(n > 0 for n in parts)
    stage_ops = row('stage total')[1]
    assert sum(parts) + row('other (in the stage, unlabelled)')[1] == pytest.approx(stage_ops,
                                                                                 abs=1)
    assert 0 < stage_ops <= head[1] and own[1] == pytest.approx(head[1] + remember[1], abs=1)
    assert remember[1] > 0 and float(table.split(' ops/frame')[0].split(', ')[-1]) > 0
    # FLOPs: the stages' products are counted (attention's too), the unlabelled rest of a
    # stage does none, and the base's frame has its convolutions
    for label in ('local projection', 'global projection', 'attention', 'combine + sigma'):
        assert row(label)[2] > 0
    assert row('other (in the stage, unlabelled)')[2] == pytest.approx(0, abs=0.1)
    assert row('stage total')[2] <= row('head (stages + stop)')[2]
    assert float(table.split(' MFLOP/frame')[0].split(', ')[-1]) > 0
    # the json carries the same figures (cost_report.py reads them)
    saved = json.loads((tmp_path / 'b.json').read_text())
    first_table = saved['runs'][-1]['breakdown'][0]
    assert first_table['delta'] == 1.0 and first_table['stages'] == 4.0
    assert first_table['own'] == pytest.approx(first_table['head'] + first_table['remember'])
    assert first_table['own'] == pytest.approx(own[0], abs=0.006)
    assert first_table['parts']['stage total'] == pytest.approx(row('stage total')[0], abs=0.006)
    assert saved['params']['added'] > 0 and saved['params']['base'] > saved['params']['added']
    assert saved['adapter'] == 'TwoStageAdapter'


def test_profiled_flops_are_the_products_of_each_labelled_range():
    """``profile_parts`` counts each matrix product's 2 M N K (and attention's two products)
    in every labelled range around it, a stage's parts inside the stage."""
    tool = load_tool('tools/analysis_tools/benchmark.py')
    x, w = torch.randn(6, 8), torch.randn(5, 8)
    q, k = torch.randn(1, 2, 6, 4), torch.randn(1, 2, 3, 4)  # (B, heads, N / M, d)

    def run(_):
        with torch.profiler.record_function(f'{tool.STAGE}1'):
            with torch.profiler.record_function(tool.part_labels.GLOBAL):
                torch.nn.functional.linear(x, w)
            with torch.profiler.record_function(tool.part_labels.ATTENTION):
                torch.nn.functional.scaled_dot_product_attention(q, k, k)
        x @ w.t()  # in the frame, outside the stage
    parts = tool.profile_parts(run, [None] * 3, 1, torch.device('cpu'))
    linear, attention = 2 * 6 * 8 * 5, 2 * 2 * 6 * 3 * (4 + 4)
    assert parts[(tool.FLOPS, (1, tool.part_labels.GLOBAL))] == linear
    assert parts[(tool.FLOPS, (1, tool.part_labels.ATTENTION))] == attention
    assert parts[(tool.FLOPS, (1, 'stage'))] == linear + attention
    assert parts[(tool.FLOPS, tool.FRAME)] == 2 * linear + attention


def test_parts_are_labelled_only_while_a_profiler_records():
    """``profiled``: a record_function in a torch.profiler trace, nothing outside one (an
    unrecorded record_function still costs an op dispatch per part and frame)."""
    with profiled('ssga/test_part') as outside:
        torch.ones(3).sum()
    assert outside is None  # contextlib.nullcontext, no record_function entered
    with torch.profiler.profile() as prof:
        with profiled('ssga/test_part'):
            torch.ones(3).sum()
    assert 'ssga/test_part' in {event.key for event in prof.key_averages()}


def test_cost_page_reads_the_benchmark_and_interpolates_the_toy_stage_count(tmp_path):
    """Every figure of the page follows from the benchmark's json: ratios, own work in % of
    the profiled base, and the own work at the study's delta-0.9 stage count."""
    tool = load_tool('tools/analysis_tools/cost_report.py')
    parts = {'RoI extraction': 4.0, 'stage total': 40.0}

    def table(delta, head, remember):
        return dict(delta=delta, stages=4.0 if delta == 1.0 else 1.0, base=2000.0, parts=parts,
                    head=head, remember=remember, own=head + remember, frame=2100.0)
    result = dict(input_shape=[608, 1024], num_frames=4, warmup=5, adapter='TwoStageAdapter',
                  memory=dict(bytes=50 * 2**20, dtype='torch.float32', frames=4),
                  params=dict(base=40e6, added=5e6),
                  runs=[dict(device='Some CPU (2 torch threads)', base_s=3.0, matched_base_s=2.5,
                             matched_proposals=300,
                             rows=[dict(delta=1.0, seconds=2.6, latency_ratio=2.6 / 3.0,
                                        matched_latency_ratio=2.6 / 2.5),
                                   dict(delta=-1.0, seconds=2.52, latency_ratio=2.52 / 3.0,
                                        matched_latency_ratio=2.52 / 2.5)],
                             breakdown=[table(1.0, 60.0, 20.0), table(-1.0, 15.0, 20.0)])])
    work = tmp_path / 'work'
    work.mkdir()
    (work / 'cfg.json').write_text(json.dumps(result))
    study = tmp_path / 'study'
    study.mkdir()
    (study / 'benchmark.json').write_text(json.dumps(dict(rows=[
        dict(delta=1.0, stages=4.0), dict(delta=0.9, stages=3.0)])))
    out = tmp_path / 'cost.md'
    tool.main(['configs/cfg.py', '--work-dir', str(work), '--out', str(out),
               '--study', str(study)])  # the json exists: nothing is re-timed
    page = out.read_text()
    assert '## cfg.py' in page and 'two-stage base, input 608x1024' in page
    assert 'on Some CPU (2 torch threads)' in page
    assert '| base at 300 proposals (matched) | 2500.0 | 0.833 | 1.000 |' in page
    assert '| +SSGA, 4 stages | 2600.0 | 0.867 | 1.040 |' in page
    assert '| **own work: head + remember** | 80.00 | 4.00% | 35.00 | 1.75% |' in page
    # 3 stages: 35 + 2 / 3 * (80 - 35) = 65 ms, 3.25% of 2000 ms
    assert 'runs 3.00 stages a frame' in page and '65.0 ms, 3.25% of the base' in page
    assert 'SSGA adds 5.00 M (12.5% of the base)' in page and '50.00 MB per stored frame' in page
