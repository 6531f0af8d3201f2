"""VIDMetric against hand-computed AP (COCO, ImageNet VID, speed bins, degraded split)."""
import json
import math

import numpy as np
import pytest
import torch
from mmdet.registry import METRICS
from mmdet.structures import DetDataSample, TrackDataSample
from mmengine.evaluator import Evaluator
from mmengine.structures import InstanceData

import ssga_mmdet  # noqa: F401  (registers VIDMetric)
from ssga_mmdet.evaluation import (motion_ious, small_object_iou_thr, speed_bin,
                                   vid_average_precisions)
from ssga_mmdet.evaluation.vid_ap import devkit_iou, image_matches

CLASSES = ('cat', 'dog')
# ids and order differ from CLASSES on purpose: labels must map by name
CATEGORIES = [dict(id=7, name='dog'), dict(id=3, name='cat')]
CAT = 0  # label of 'cat'


def write_json(tmp_path, images, annotations):
    for i, ann in enumerate(annotations, 1):
        ann.setdefault('id', i)
        ann.setdefault('iscrowd', 0)
        ann.setdefault('category_id', 3)
        ann['area'] = ann['bbox'][2] * ann['bbox'][3]
    for img in images:
        img.setdefault('width', 640)
        img.setdefault('height', 480)
        img.setdefault('file_name', f'{img["id"]}.jpg')
    path = tmp_path / 'ann.json'
    path.write_text(json.dumps(dict(categories=CATEGORIES, videos=[], images=images,
                                    annotations=annotations)))
    return str(path)


def frame(img_id, boxes, scores, labels=None, **meta):
    """A DetDataSample with predictions; boxes xyxy."""
    sample = DetDataSample(metainfo=dict(img_id=img_id, ori_shape=(480, 640), **meta))
    pred = InstanceData()
    pred.bboxes = torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4)
    pred.scores = torch.tensor(scores, dtype=torch.float32)
    pred.labels = torch.tensor([CAT] * len(scores) if labels is None else labels)
    sample.pred_instances = pred
    return sample


def build_metric(ann_file, **kwargs):
    metric = METRICS.build(dict(type='VIDMetric', ann_file=ann_file, **kwargs))
    metric.dataset_meta = dict(classes=CLASSES)
    return metric


def evaluate(metric, samples):
    metric.process({}, [s.to_dict() for s in samples])
    return metric.evaluate(len(samples))


# ---------------------------------------------------------------------------- hand AP
def two_image_set(tmp_path, degraded=None):
    """Image 1: GT A. Image 2: GT B and C. All cats, all large (area > 96^2)."""
    images = [dict(id=1), dict(id=2)]
    if degraded is not None:
        for img, flag in zip(images, degraded):
            img['degraded'] = flag
    anns = [dict(image_id=1, bbox=[0, 0, 100, 100]),
            dict(image_id=2, bbox=[200, 200, 100, 100]),
            dict(image_id=2, bbox=[400, 50, 120, 120])]
    return write_json(tmp_path, images, anns)


def tp_fp_tp_detections():
    # scores .9 exact on A (TP), .8 on nothing (FP, large), .7 exact on B (TP); C is missed
    return [frame(1, [[0, 0, 100, 100], [300, 300, 420, 420]], [0.9, 0.8]),
            frame(2, [[200, 200, 300, 300]], [0.7])]


def test_tp_fp_tp_ordering_gives_hand_computed_ap(tmp_path):
    metrics = evaluate(build_metric(two_image_set(tmp_path)), tp_fp_tp_detections())
    # VOC all-point: precision 1, 1/2, 2/3 at recall 1/3, 1/3, 2/3 -> 1/3*1 + 1/3*2/3 = 5/9
    assert metrics['vid/vid_AP50'] == round(5 / 9, 3)
    assert metrics['vid/cat_vid_AP50'] == round(5 / 9, 3)
    # COCO 101-point: recall thresholds 0..0.33 -> 1, 0.34..0.66 -> 2/3: (34 + 22) / 101
    coco = round(56 / 101, 3)
    assert metrics['vid/bbox_mAP'] == metrics['vid/bbox_mAP_50'] == coco
    assert metrics['vid/bbox_mAP_75'] == metrics['vid/bbox_mAP_l'] == coco
    assert metrics['vid/cat_bbox_AP'] == coco
    assert metrics['vid/bbox_mAP_s'] == metrics['vid/bbox_mAP_m'] == -1.0  # no such GT
    assert 'vid/dog_vid_AP50' not in metrics and 'vid/dog_bbox_AP' not in metrics


def test_vid_ap_function_against_hand_value():
    a = image_matches(np.array([[0, 0, 99, 99], [300, 300, 399, 399]]), np.array([.9, .8]),
                      np.array([0, 0]), np.array([[0, 0, 99, 99]]), np.array([0]),
                      np.array([0]), num_groups=1)
    b = image_matches(np.array([[200, 200, 299, 299]]), np.array([.7]), np.array([0]),
                      np.array([[200, 200, 299, 299], [0, 0, 50, 50]]), np.array([0, 0]),
                      np.array([0, 0]), num_groups=1)
    ap, num_pos = vid_average_precisions([a, b], np.array([True]), num_classes=2)
    assert ap[0] == pytest.approx(5 / 9, abs=1e-6) and math.isnan(ap[1])
    assert num_pos.tolist() == [3, 0]


def test_devkit_matching_takes_next_free_gt():
    # The .8 detection's best GT (G1) is taken by the .9 one; the devkit lets it take G2
    # (IoU 86*101 / (2*101*101 - 86*101) = 0.741 >= 0.5), PASCAL VOC would call it FP.
    gts = np.array([[0, 0, 100, 100], [20, 0, 120, 100]])
    dets = np.array([[0, 0, 100, 100], [5, 0, 105, 100]])
    assert devkit_iou(dets[1:], gts[1:])[0, 0] == pytest.approx(86 * 101 / (2 * 101**2 - 86 * 101))
    m = image_matches(dets, np.array([.9, .8]), np.array([0, 0]), gts, np.array([0, 0]),
                      np.array([0, 0]), num_groups=1)
    ap, _ = vid_average_precisions([m], np.array([True]), num_classes=1)
    assert ap[0] == pytest.approx(1.0)


# ---------------------------------------------------------------------------- small objects
def test_small_object_threshold_by_hand():
    # 8x8 json box = 9x9 inclusive pixels: 81 / (19 * 19); a 100x100 box keeps 0.5
    thr = small_object_iou_thr(np.array([[10, 10, 18, 18], [0, 0, 99, 99]]))
    assert thr == pytest.approx([81 / 361, 0.5])


def test_small_object_rule_vid_counts_what_coco_misses(tmp_path):
    ann = write_json(tmp_path, [dict(id=1)], [dict(image_id=1, bbox=[10, 10, 8, 8])])
    # shifted 4 px: continuous IoU 32/96 = 0.333 (< 0.5, COCO miss); inclusive-pixel IoU
    # 45/117 = 0.385 >= thr 81/361 = 0.224 (VID hit)
    det = [14, 10, 22, 18]
    assert devkit_iou(np.array([det]), np.array([[10, 10, 18, 18]]))[0, 0] == \
        pytest.approx(45 / 117)
    metrics = evaluate(build_metric(ann), [frame(1, [det], [0.9])])
    assert metrics['vid/vid_AP50'] == 1.0
    assert metrics['vid/bbox_mAP_50'] == 0.0 and metrics['vid/bbox_mAP'] == 0.0


def test_small_object_below_its_threshold_is_a_miss(tmp_path):
    ann = write_json(tmp_path, [dict(id=1)], [dict(image_id=1, bbox=[10, 10, 8, 8])])
    # shifted 7 px: inclusive IoU 18/144 = 0.125 < 0.224
    metrics = evaluate(build_metric(ann), [frame(1, [[17, 10, 25, 18]], [0.9])])
    assert metrics['vid/vid_AP50'] == 0.0


# ---------------------------------------------------------------------------- motion IoU
def test_motion_iou_of_a_box_moving_one_pixel_per_frame():
    images = [dict(id=f + 1, video_id=1, frame_id=f) for f in range(3)]
    images += [dict(id=10, video_id=2, frame_id=0), dict(id=11, video_id=2, frame_id=11),
               dict(id=12, video_id=2, frame_id=10), dict(id=20)]
    anns = [dict(id=f + 1, image_id=f + 1, instance_id=1, bbox=[f, 0, 9, 9]) for f in range(3)]
    anns += [dict(id=10, image_id=10, instance_id=2, bbox=[0, 0, 20, 20]),
             dict(id=11, image_id=11, instance_id=2, bbox=[0, 0, 20, 20]),  # 11 frames away
             dict(id=12, image_id=10, instance_id=3, bbox=[50, 50, 20, 20]),
             dict(id=13, image_id=12, instance_id=3, bbox=[50, 50, 20, 20]),  # 10 away
             dict(id=14, image_id=20, instance_id=4, bbox=[0, 0, 5, 5])]  # no video
    ious = motion_ious(images, anns)
    # 10-px-wide inclusive box shifted d px: IoU (10 - d) / (10 + d)
    assert ious[1] == pytest.approx((9 / 11 + 8 / 12) / 2)
    assert ious[2] == pytest.approx(9 / 11)
    assert ious[3] == pytest.approx((9 / 11 + 8 / 12) / 2)
    assert math.isnan(ious[10]) and math.isnan(ious[11]) and math.isnan(ious[14])
    assert ious[12] == ious[13] == 1.0
    assert [speed_bin(ious[i]) for i in (1, 2, 10, 12)] == ['medium', 'medium', 'fast', 'slow']


def test_speed_bin_edges():
    assert speed_bin(0.9) == speed_bin(0.7) == 'medium'
    assert speed_bin(0.9000001) == 'slow' and speed_bin(0.6999999) == 'fast'
    assert speed_bin(float('nan')) == 'fast'


# ---------------------------------------------------------------------------- speed bins
def speed_set(tmp_path):
    """Video 1, frames 0-2: S stationary (slow), F jumping 50 px per frame (fast).
    Video 2: one frame without GT."""
    images = [dict(id=f + 1, video_id=1, frame_id=f) for f in range(3)]
    images.append(dict(id=4, video_id=2, frame_id=0))
    anns = []
    for f in range(3):
        anns.append(dict(image_id=f + 1, instance_id=1, bbox=[0, 0, 100, 100]))
        anns.append(dict(image_id=f + 1, instance_id=2, bbox=[200 + 50 * f, 0, 40, 40]))
    return write_json(tmp_path, images, anns)


def speed_detections():
    return [frame(1, [[0, 0, 100, 100], [400, 300, 440, 340]], [0.9, 0.8]),  # S; FP
            frame(2, [[250, 0, 290, 40]], [0.7]),  # F exact
            frame(3, [], []),
            frame(4, [[100, 300, 140, 340]], [0.75])]  # FP in an image without GT


def test_speed_bins_ignore_other_bins_gt(tmp_path):
    metrics = evaluate(build_metric(speed_set(tmp_path)), speed_detections())
    # ranking .9 S, .8 FP(img 1), .75 FP(img 4), .7 F; 3 S and 3 F boxes
    # all: TP FP FP TP over 6 GT -> 1/6 * 1 + 1/6 * 1/2
    assert metrics['vid/vid_AP50'] == round(1 / 4, 3)
    # slow: F ignored, its detection is neither TP nor FP; FGFA weights the FPs: img 1
    # (overlaps no GT, 1 of its 2 GT ignored) 1/2, img 4 (no GT) 3/6 GT are slow = 1/2
    assert metrics['vid/vid_AP50_slow'] == round(1 / 3, 3)
    # fast: S's detection ignored; TP at recall 1/3 with precision 1 / (1 + .5 + .5)
    assert metrics['vid/vid_AP50_fast'] == round(1 / 6, 3)
    # COCO: unmatched detections are full FPs; matched-to-ignored ones vanish
    assert metrics['vid/bbox_mAP'] == round((17 + 17 / 2) / 101, 3)
    assert metrics['vid/bbox_mAP_slow'] == metrics['vid/bbox_mAP_50_slow'] == \
        round(34 / 101, 3)
    assert metrics['vid/bbox_mAP_fast'] == round(34 / 3 / 101, 3)
    assert not any(k.endswith('_medium') for k in metrics)  # no medium GT: not reported


# ---------------------------------------------------------------------------- degraded
def test_degraded_and_clean_split(tmp_path):
    ann = two_image_set(tmp_path, degraded=[False, True])
    metrics = evaluate(build_metric(ann), tp_fp_tp_detections())
    assert metrics['vid/vid_AP50_clean'] == 1.0  # TP then FP, 1 GT
    assert metrics['vid/vid_AP50_degraded'] == 0.5  # 1 of 2 GT, no FP
    assert metrics['vid/bbox_mAP_clean'] == 1.0
    assert metrics['vid/bbox_mAP_degraded'] == metrics['vid/bbox_mAP_75_degraded'] == \
        round(51 / 101, 3)
    assert metrics['vid/vid_AP50'] == round(5 / 9, 3)


def test_degraded_flag_on_some_images_only_raises(tmp_path):
    images = [dict(id=1, degraded=True), dict(id=2)]
    ann = write_json(tmp_path, images, [dict(image_id=1, bbox=[0, 0, 50, 50])])
    with pytest.raises(ValueError, match='degraded'):
        evaluate(build_metric(ann), [frame(1, [], []), frame(2, [], [])])


# ---------------------------------------------------------------------------- input forms
def test_track_samples_give_the_same_metrics_as_det_samples(tmp_path):
    ann = speed_set(tmp_path)
    expected = evaluate(build_metric(ann), speed_detections())

    def track(frames, **meta):
        sample = TrackDataSample(metainfo=meta)
        sample.video_data_samples = frames
        return sample

    dets = speed_detections()
    for d in dets:
        d.set_metainfo(dict(ori_video_length=3 if d.img_id < 4 else 1))
    one_per_frame = [track([d]) for d in dets]
    whole_videos = [track(dets[:3]), track(dets[3:])]
    keyed = [track([dets[0], dets[1]], key_frames_inds=[1]), track([dets[0], dets[2]]),
             track([dets[2]]), track([dets[3]])]
    for samples in (one_per_frame, whole_videos, keyed):
        # size = number of videos (as ValLoop passes it); every frame must still count
        metric = build_metric(ann)
        metric.process({}, [s.to_dict() for s in samples])
        assert metric.evaluate(2) == expected


def test_through_mmengine_evaluator_with_track_samples(tmp_path):
    # the path ValLoop takes: Evaluator turns data elements into dicts before `process`
    ann = speed_set(tmp_path)
    expected = evaluate(build_metric(ann), speed_detections())
    evaluator = Evaluator(build_metric(ann))
    evaluator.dataset_meta = dict(classes=CLASSES)
    for det in speed_detections():
        det.set_metainfo(dict(ori_video_length=3 if det.img_id < 4 else 1))
        sample = TrackDataSample()
        sample.video_data_samples = [det]
        evaluator.process([sample])
    assert evaluator.evaluate(2) == expected


def test_repeated_image_is_counted_once(tmp_path):
    ann = two_image_set(tmp_path)
    dets = tp_fp_tp_detections()
    assert evaluate(build_metric(ann), dets + [dets[0]]) == \
        evaluate(build_metric(ann), tp_fp_tp_detections())


# ---------------------------------------------------------------------------- errors, files
def test_unknown_image_id_raises(tmp_path):
    metric = build_metric(two_image_set(tmp_path))
    with pytest.raises(ValueError, match='image id 99'):
        metric.process({}, [frame(99, [[0, 0, 1, 1]], [0.5]).to_dict()])


def test_label_out_of_range_raises(tmp_path):
    metric = build_metric(two_image_set(tmp_path))
    with pytest.raises(ValueError, match=r'outside \[0, 2\)'):
        metric.process({}, [frame(1, [[0, 0, 1, 1]], [0.5], labels=[2]).to_dict()])


def test_class_missing_from_ann_file_raises(tmp_path):
    metric = build_metric(two_image_set(tmp_path))
    metric.dataset_meta = dict(classes=('cat', 'bird'))
    metric.process({}, [frame(1, [], []).to_dict()])
    with pytest.raises(ValueError, match='bird'):
        metric.evaluate(1)


def test_leaderboard_and_raw_results_files(tmp_path):
    prefix = str(tmp_path / 'out' / 'vid')
    metrics = evaluate(build_metric(two_image_set(tmp_path, degraded=[False, True]),
                                    outfile_prefix=prefix), tp_fp_tp_detections())
    board = json.loads((tmp_path / 'out' / 'vid.leaderboard.json').read_text())
    assert board['subsets']['all']['vid_AP50'] == pytest.approx(5 / 9)
    assert board['subsets']['all']['per_class']['cat']['num_gt_boxes'] == 3
    assert board['subsets']['all']['per_class']['dog']['vid_AP50'] is None
    assert board['subsets']['degraded']['num_images'] == 1
    assert metrics['vid/bbox_mAP'] == round(board['subsets']['all']['bbox_mAP'], 3)
    markdown = (tmp_path / 'out' / 'vid.leaderboard.md').read_text()
    assert '| all | 2 | 3 | 55.4 |' in markdown and 'VID AP50 (%)' in markdown
    raw = json.loads((tmp_path / 'out' / 'vid.bbox.json').read_text())
    assert len(raw) == 3
    assert raw[0] == dict(image_id=1, category_id=3, bbox=[0.0, 0.0, 100.0, 100.0],
                          score=pytest.approx(0.9))


def test_format_only_writes_results_and_returns_nothing(tmp_path):
    prefix = str(tmp_path / 'fmt')
    metrics = evaluate(build_metric(two_image_set(tmp_path), format_only=True,
                                    outfile_prefix=prefix), tp_fp_tp_detections())
    assert metrics == {}
    assert len(json.loads((tmp_path / 'fmt.bbox.json').read_text())) == 3


# ---------------------------------------------------------------------------- cross-checks
def reference_vid_ap(images, counted, num_classes):
    """A loop-by-loop port of FGFA's vid_eval_motion logic, to check the vectorised code."""
    groups = [g for im in images for (_, _, g) in im['gts']]
    empty_weight = sum(counted[g] for g in groups) / len(groups) if groups else 1.0
    records, npos = [], [0] * num_classes
    for im in images:
        gts = im['gts']
        for _, label, g in gts:
            npos[label] += counted[g]
        detected = [False] * len(gts)
        for box, score, label in sorted(im['dets'], key=lambda d: -d[1]):
            ovmax, kmax, ov_ig, ov_nig = -1, -1, -1, -1
            for k, (gbox, glabel, g) in enumerate(gts):
                ov = devkit_iou(np.array([box]), np.array([gbox]))[0, 0]
                w, h = gbox[2] - gbox[0] + 1, gbox[3] - gbox[1] + 1
                thr = min(0.5, w * h / ((w + 10) * (h + 10)))
                if ov >= thr and ov > ovmax and not detected[k] and label == glabel:
                    ovmax, kmax = ov, k
                if not counted[g] and ov > ov_ig:
                    ov_ig = ov
                if counted[g] and ov > ov_nig:
                    ov_nig = ov
            if kmax >= 0:
                detected[kmax] = True
                tp, fp = float(counted[gts[kmax][2]]), 0.0
            elif ov_nig > ov_ig:
                tp, fp = 0.0, 1.0
            elif ov_ig > ov_nig:
                tp, fp = 0.0, 0.0
            elif not gts:
                tp, fp = 0.0, empty_weight
            else:
                tp, fp = 0.0, sum(not counted[g] for _, _, g in gts) / len(gts)
            records.append((score, label, tp, fp))
    records.sort(key=lambda r: -r[0])
    aps = []
    for cls in range(num_classes):
        if npos[cls] == 0:
            aps.append(float('nan'))
            continue
        tp = np.cumsum([r[2] for r in records if r[1] == cls])
        fp = np.cumsum([r[3] for r in records if r[1] == cls])
        rec, prec = tp / npos[cls], tp / np.maximum(tp + fp, np.finfo(np.float64).eps)
        mrec, mpre = np.concatenate(([0.], rec, [1.])), np.concatenate(([0.], prec, [0.]))
        for i in range(mpre.size - 1, 0, -1):
            mpre[i - 1] = max(mpre[i - 1], mpre[i])
        i = np.where(mrec[1:] != mrec[:-1])[0]
        aps.append(float(np.sum((mrec[i + 1] - mrec[i]) * mpre[i + 1])))
    return np.array(aps)


def random_images(rng, num_images=30, num_classes=3, num_groups=3):
    images = []
    for _ in range(num_images):
        gts = []
        for _ in range(rng.integers(0, 5)):
            x, y, size = (int(v) for v in rng.integers([0, 0, 3], [200, 200, 60]))
            gts.append(([x, y, x + size, y + int(size * rng.uniform(0.5, 1.5))],
                        int(rng.integers(num_classes)), int(rng.integers(num_groups))))
        dets = []
        for box, label, _ in gts:  # jittered hits, sometimes with the wrong class
            for _ in range(rng.integers(0, 3)):
                jitter = [int(v) for v in rng.integers(-6, 7, size=4)]
                dets.append(([box[0] + jitter[0], box[1] + jitter[1],
                              box[2] + max(jitter[2], -2), box[3] + max(jitter[3], -2)],
                             float(rng.random()),
                             label if rng.random() < 0.8 else int(rng.integers(num_classes))))
        for _ in range(rng.integers(0, 3)):  # background detections
            x, y = (int(v) for v in rng.integers(0, 250, size=2))
            dets.append(([x, y, x + 20, y + 20], float(rng.random()),
                         int(rng.integers(num_classes))))
        images.append(dict(gts=gts, dets=dets))
    return images


@pytest.mark.parametrize('seed', [0, 1, 2])
@pytest.mark.parametrize('counted', [(True, True, True), (True, False, False),
                                     (False, True, True)])
def test_vid_ap_matches_a_reference_port_of_fgfa(seed, counted):
    images = random_images(np.random.default_rng(seed))
    matches = [image_matches(
        np.array([d[0] for d in im['dets']]).reshape(-1, 4),
        np.array([d[1] for d in im['dets']]), np.array([d[2] for d in im['dets']]),
        np.array([g[0] for g in im['gts']]).reshape(-1, 4),
        np.array([g[1] for g in im['gts']]), np.array([g[2] for g in im['gts']]),
        num_groups=3) for im in images]
    ap, _ = vid_average_precisions(matches, np.array(counted), num_classes=3)
    np.testing.assert_allclose(ap, reference_vid_ap(images, counted, 3), rtol=0, atol=1e-12)


def test_coco_numbers_equal_mmdet_coco_metric(tmp_path):
    rng = np.random.default_rng(3)
    images, anns, dets = [], [], []
    for img_id, im in enumerate(random_images(rng, num_classes=2), 1):
        images.append(dict(id=img_id, width=640, height=480, file_name=f'{img_id}.jpg'))
        for box, label, _ in im['gts']:
            anns.append(dict(id=len(anns) + 1, image_id=img_id, category_id=label + 1,
                             bbox=[box[0], box[1], box[2] - box[0], box[3] - box[1]],
                             area=(box[2] - box[0]) * (box[3] - box[1]), iscrowd=0))
        dets.append(frame(img_id, [d[0] for d in im['dets']], [d[1] for d in im['dets']],
                          labels=[d[2] for d in im['dets']]))
    path = tmp_path / 'coco.json'
    path.write_text(json.dumps(dict(images=images, annotations=anns, categories=[
        dict(id=1, name='cat'), dict(id=2, name='dog')])))
    ours = evaluate(build_metric(str(path)), dets)
    coco_metric = METRICS.build(dict(type='CocoMetric', ann_file=str(path)))
    coco_metric.dataset_meta = dict(classes=CLASSES)
    theirs = evaluate(coco_metric, dets)
    for key in ('bbox_mAP', 'bbox_mAP_50', 'bbox_mAP_75', 'bbox_mAP_s', 'bbox_mAP_m',
                'bbox_mAP_l'):
        assert ours[f'vid/{key}'] == theirs[f'coco/{key}'], key
