"""tools/analysis_tools/stage_diagnostics.py: its metrics on hand-made records whose answers
are known by hand, its ground-truth reading, and its recording on a tiny two-stage SSGA model
(every stage runs, the memory resets per video)."""
import json

import numpy as np
import pytest
import torch

from tests.tool_loading import load_tool

sd = load_tool('tools/analysis_tools/stage_diagnostics.py')

GT_BOX = [10., 10., 30., 30.]
BG_BOX = [60., 60., 80., 80.]  # IoU 0 with GT_BOX


def record(img_id, probs, boxes):
    """probs / boxes: one (N, K) / (N, 4) list per stage, base first."""
    return dict(img_id=img_id, video_id=1, frame_id=img_id,
                probs=[np.asarray(p, np.float64) for p in probs],
                boxes=[np.asarray(b, np.float64) for b in boxes])


def gt(boxes, labels, degraded=None):
    return dict(boxes=np.asarray(boxes, np.float64).reshape(-1, 4),
                labels=np.asarray(labels, np.int64), degraded=degraded)


def test_class_split_and_background():
    """Two frames, one GT each (class 0 on a degraded frame, class 1 on a clean one): the
    base puts the right class on top, the stage swaps it; one background object each."""
    gts = {1: gt([GT_BOX], [0], True), 2: gt([GT_BOX], [1], False)}
    boxes = [GT_BOX, BG_BOX]
    records = [
        record(1, probs=[[[.8, .1], [.1, .2]], [[.3, .6], [.4, .1]]], boxes=[boxes, boxes]),
        record(2, probs=[[[.1, .7], [.3, .1]], [[.6, .2], [.2, .1]]], boxes=[boxes, boxes]),
    ]
    summary = sd.summarize(records, gts, num_classes=2)
    assert list(summary) == ['all', 'degraded', 'clean']
    base, s1 = summary['all']['base'], summary['all']['s1']
    assert (base['num_fg'], base['num_bg']) == (2, 2)
    assert base['acc'] == 1.0 and s1['acc'] == 0.0
    assert base['p_gt'] == pytest.approx((.8 + .7) / 2)
    assert s1['p_gt'] == pytest.approx((.3 + .2) / 2)
    assert base['bg_max'] == pytest.approx((.2 + .3) / 2)
    assert s1['bg_max'] == pytest.approx((.4 + .2) / 2)
    assert summary['degraded']['base']['p_gt'] == pytest.approx(.8)
    assert summary['clean']['s1']['bg_max'] == pytest.approx(.2)
    # base: per class, the GT frame's detection outranks the other frame's false one
    assert base['ap50'] == pytest.approx(1.0)
    # s1, class 0: frame 2's false 0.6 and frame 1's background 0.4 rank above frame 1's
    # TP (0.3): precision 1/3 at the TP; class 1: frame 1's false 0.6 above frame 2's TP
    # (0.2), the background objects' 0.1 below it: 1/2
    assert s1['ap50_per_class'] == pytest.approx([1 / 3, 1 / 2])
    assert s1['ap50'] == pytest.approx(5 / 12)


def test_objectness_and_class_split_swapped_with_the_base():
    """One GT of class 0 and one background object: the base is sure of the class but not
    of the object, the stage the other way round; the swaps combine them."""
    gts = {1: gt([GT_BOX], [0], False)}
    moved = [11., 11., 31., 31.]  # the stage's boxes
    rec = record(1, probs=[[[.3, .1], [.1, .1]], [[.36, .54], [.05, .05]]],
                 boxes=[[GT_BOX, BG_BOX], [moved, BG_BOX]])
    (names, [swapped]) = sd.objectness_swaps([rec])
    assert names == ['s1 obj, base split', 'base obj, s1 split']
    # s1 objectness .9 / .1 with the base split .75 / .25 and .5 / .5
    np.testing.assert_allclose(swapped['probs'][1], [[.675, .225], [.05, .05]])
    # base objectness .4 / .2 with s1's split .4 / .6 and .5 / .5
    np.testing.assert_allclose(swapped['probs'][2], [[.16, .24], [.1, .1]])
    assert all(np.array_equal(b, rec['boxes'][1]) for b in swapped['boxes'][1:])
    summary = sd.summarize([rec], gts, 2, swaps=True)
    rows = summary['clean']
    assert list(rows) == ['base', 's1', 's1 obj, base split', 'base obj, s1 split']
    assert rows['s1']['acc'] == 0.0 and rows['s1 obj, base split']['acc'] == 1.0
    assert rows['s1 obj, base split']['p_gt'] == pytest.approx(.675)
    assert rows['base obj, s1 split']['bg_max'] == pytest.approx(.1)
    assert 'degraded' not in summary and 's1 obj, base split' not in sd.summarize(
        [rec], gts, 2)['all']
    assert 'base obj, s1 split' in sd.format_table(summary)


def test_objects_between_the_thresholds_are_neither():
    gts = {1: gt([GT_BOX], [0])}
    half = [10., 10., 30., 40.]  # IoU 400 / 600 = 0.67 -> fg; [10, 10, 30, 60]: 0.4 -> neither
    rec = record(1, probs=[[[.9, .1], [.5, .5]]], boxes=[[half, [10., 10., 30., 60.]]])
    m = sd.summarize([rec], gts, 2, ('all', ))['all']['base']
    assert (m['num_fg'], m['num_bg']) == (1, 0)


def test_ap_by_hand():
    """Class 0, two frames, two GT: ranking TP, FP, TP -> (1/1 + 2/3) / 2; perfect -> 1."""
    gt_boxes = {1: np.asarray([GT_BOX]), 2: np.asarray([GT_BOX])}
    box = np.asarray(GT_BOX)
    dets = [(.9, 1, box), (.8, 2, np.asarray(BG_BOX)), (.7, 2, box)]
    assert sd.average_precision(dets, gt_boxes) == pytest.approx((1 + 2 / 3) / 2)
    assert sd.average_precision([(.9, 1, box), (.7, 2, box)], gt_boxes) == pytest.approx(1.0)
    # a duplicate of a matched GT is a FP; one GT missed halves the AP
    assert sd.average_precision([(.9, 1, box), (.8, 1, box)], gt_boxes) == pytest.approx(0.5)
    assert sd.average_precision([], {1: np.zeros((0, 4))}) is None


def test_ap_half_after_nms():
    """Stage boxes and NMS: two overlapping boxes of one frame collapse to one; a FP on the
    other frame outranks the TP: AP = 1/2 (one GT, TP at rank 2)."""
    gts = {1: gt([GT_BOX], [0]), 2: gt(np.zeros((0, 4)), [])}
    near = [11., 11., 31., 31.]  # IoU with GT_BOX 0.82: suppressed by the 0.9 box
    records = [record(1, probs=[[[.7], [.6]]], boxes=[[GT_BOX, near]]),
               record(2, probs=[[[.9]]], boxes=[[GT_BOX]])]
    m = sd.summarize(records, gts, 1, ('all', ))['all']['base']
    assert m['ap50'] == pytest.approx(0.5)
    # below the score threshold nothing is detected: AP 0
    records = [record(1, probs=[[[.04]]], boxes=[[GT_BOX]])]
    assert sd.summarize(records, {1: gts[1]}, 1, ('all', ))['all']['base']['ap50'] == 0.0


def test_load_gts(tmp_path):
    data = dict(categories=[dict(id=7, name='b'), dict(id=3, name='a')],
                videos=[dict(id=1)],
                images=[dict(id=1, video_id=1, frame_id=0, degraded=True),
                        dict(id=2, video_id=1, frame_id=1)],
                annotations=[dict(id=1, image_id=1, category_id=7, bbox=[1, 2, 3, 4]),
                             dict(id=2, image_id=2, category_id=3, bbox=[0, 0, 5, 5],
                                  iscrowd=1)])
    path = tmp_path / 'ann.json'
    path.write_text(json.dumps(data))
    gts, classes, has_degraded = sd.load_gts(str(path))
    assert classes == ['a', 'b'] and not has_degraded
    np.testing.assert_allclose(gts[1]['boxes'], [[1, 2, 4, 6]])
    assert gts[1]['labels'].tolist() == [1] and len(gts[2]['boxes']) == 0
    # without "degraded" on every image only 'all' can be reported
    rec = record(1, probs=[[[.1, .9]]], boxes=[[[1, 2, 4, 6]]])
    summary = sd.summarize([rec], gts, 2, ('all', ))
    assert list(summary) == ['all'] and summary['all']['base']['acc'] == 1.0


def test_clean_frames_split_by_a_degraded_past(tmp_path):
    """Video 1: clean, degraded, then four clean frames; video 2 starts clean after it. With
    a memory of 2 frames, frames 2 and 3 of video 1 are clean with a degraded past (frame 1
    among their previous two), frames 0, 4, 5 and video 2's are clean with a clean past; the
    order of the json's images does not matter, video order does."""
    flags = [False, True, False, False, False, False]
    images = [dict(id=i + 1, video_id=1, frame_id=i, degraded=d) for i, d in enumerate(flags)]
    images.append(dict(id=7, video_id=2, frame_id=0, degraded=False))
    data = dict(categories=[dict(id=1, name='a')], videos=[dict(id=1), dict(id=2)],
                images=images[::-1],
                annotations=[dict(id=i, image_id=i, category_id=1, bbox=[10, 10, 20, 20])
                             for i in range(1, 8)])
    path = tmp_path / 'ann.json'
    path.write_text(json.dumps(data))
    gts, _, has_degraded = sd.load_gts(str(path), past_frames=2)
    assert has_degraded
    assert [gts[i]['degraded_past'] for i in range(1, 8)] == [
        False, False, True, True, False, False, False]
    assert all(g['degraded_past'] is None for g in sd.load_gts(str(path))[0].values())
    # the base finds every GT; the stage loses the GT class on frames 3 and 4 (ids) only
    good, bad = [[.9]], [[.01]]
    records = [record(i, probs=[good, bad if i in (3, 4) else good],
                      boxes=[[GT_BOX], [GT_BOX]]) for i in range(1, 8)]
    summary = sd.summarize(records, gts, 1, tuple(sd.SPLITS))
    assert list(summary) == list(sd.SPLITS)
    assert summary['clean, degraded past']['s1']['num_frames'] == 2
    assert summary['clean, degraded past']['s1']['acc'] == 1.0  # one class: argmax is it
    assert summary['clean, degraded past']['s1']['ap50'] == 0.0  # below the score threshold
    assert summary['clean, clean past']['s1']['num_frames'] == 4
    assert summary['clean, clean past']['s1']['ap50'] == pytest.approx(1.0)
    assert summary['clean']['s1']['ap50'] == pytest.approx(4 / 6)
    assert summary['degraded']['s1']['num_frames'] == 1
    # without a memory length the two splits have no frame and are left out
    assert list(sd.summarize(records, sd.load_gts(str(path))[0], 1, tuple(sd.SPLITS))) == [
        'all', 'degraded', 'clean']


def test_record_video_runs_every_stage():
    from tests.test_two_stage_adapter import build, frame_sample
    model = build('faster_rcnn', num_stages=2).eval()
    model.ssga_head.delta = -1.0  # the model itself would stop after stage 1
    torch.manual_seed(0)
    images = torch.rand(3, 1, 3, 64, 64)
    frames = [(images[t], frame_sample(t)) for t in range(3)]
    num_classes = 3
    records = sd.record_video(model, frames, num_classes)
    assert [r['frame_id'] for r in records] == [0, 1, 2]
    for r in records:
        assert len(r['probs']) == len(r['boxes']) == 3  # base, s1, s2
        for p, b in zip(r['probs'], r['boxes']):
            assert p.shape[1] == num_classes and b.shape == (len(p), 4)
            assert np.all((p >= 0) & (p <= 1))
    # the base probabilities are the base detector's C_0 (softmax, background last)
    with torch.no_grad():
        frame, _ = model.adapter.frame_objects(model.adapter.extract_feat(images[0]),
                                               [frame_sample(0)])
    np.testing.assert_allclose(records[0]['probs'][0],
                               frame.logits[0].softmax(-1)[:, :num_classes].numpy(),
                               rtol=1e-5, atol=1e-6)
    # a new video starts from an empty memory: its first frame equals a fresh run's
    again = sd.record_video(model, frames[:1], num_classes)
    for a, b in zip(again[0]['probs'], records[0]['probs']):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
