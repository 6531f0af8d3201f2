"""ToyVID generator: determinism, the written formats (json, XML, lists) against each other
and against the ILSVRC converter, coverage of the evaluation buckets in the default val split,
and that degraded frames really lose the detail that tells the classes apart."""
import json
import sys
import xml.etree.ElementTree as ET
from collections import Counter, defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest

from ssga_mmdet.datasets import CocoVIDDataset
from ssga_mmdet import toy_vid
from ssga_mmdet.toy_vid import (DEGRADATIONS, MAX_BURST_LEN, TOY_VID_CATEGORIES,
                                         TOY_VID_CLASSES, make_toy_vid)
from ssga_mmdet.evaluation.motion_iou import SPEED_BINS, motion_ious, speed_bin

sys.path.insert(0, str(Path(__file__).parent))
from tool_loading import load_tool  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SMALL = dict(num_videos=(3, 2), num_frames=8)




def load(path):
    with open(path) as f:
        return json.load(f)


def files_under(root):
    """{relative path: bytes} of every file under ``root``."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob('*'))
            if p.is_file()}


def read_rgb(paths, image):
    return cv2.imread(str(Path(paths['img_root']) / image['file_name']))[..., ::-1]


@pytest.fixture(scope='module')
def small(tmp_path_factory):
    root = tmp_path_factory.mktemp('toy_small')
    return root, make_toy_vid(str(root), seed=0, **SMALL)


@pytest.fixture(scope='module')
def default_val(tmp_path_factory):
    # Only the val part of the default split: its videos do not depend on the train count.
    root = tmp_path_factory.mktemp('toy_val')
    paths = make_toy_vid(str(root), seed=0, num_videos=(0, 24))
    return paths, load(paths['val'])


# ------------------------------------------------------------------ determinism
def test_same_seed_gives_identical_files(small, tmp_path):
    root, _ = small
    make_toy_vid(str(tmp_path), seed=0, **SMALL)
    first, second = files_under(root), files_under(tmp_path)
    assert first.keys() == second.keys()
    assert [k for k in first if first[k] != second[k]] == []
    assert any(k.endswith('.JPEG') for k in first) and any(k.endswith('.xml') for k in first)


def test_videos_depend_on_seed_and_split_not_on_video_count(small, tmp_path):
    root, paths = small
    make_toy_vid(str(tmp_path / 'fewer'), seed=0, num_videos=(1, 1), num_frames=8)
    make_toy_vid(str(tmp_path / 'seed1'), seed=1, num_videos=(1, 1), num_frames=8)
    fewer, seed1 = files_under(tmp_path / 'fewer'), files_under(tmp_path / 'seed1')
    full = files_under(root)
    frames = [k for k in fewer if k.startswith(('Data', 'Annotations/VID'))]
    assert frames and all(fewer[k] == full[k] for k in frames)
    assert all(seed1[k] != full[k] for k in frames if k.endswith('.JPEG'))
    # Train and val videos come from different streams.
    first_train = read_rgb(paths, load(paths['train'])['images'][0]).astype(int)
    first_val = read_rgb(paths, load(paths['val'])['images'][0]).astype(int)
    assert np.abs(first_train - first_val).mean() > 10


# --------------------------------------------------------------------- formats
def test_json_fields_ids_and_boxes(small):
    _, paths = small
    instance_videos = defaultdict(set)
    for split in ('train', 'val'):
        coco = load(paths[split])
        assert coco['categories'] == TOY_VID_CATEGORIES
        assert [v['id'] for v in coco['videos']] == list(range(1, len(coco['videos']) + 1))
        assert [v['name'] for v in coco['videos']] == [
            f'{split}/toyvid_{split}_{i:04d}' for i in range(SMALL['num_videos'][split == 'val'])]
        images = {img['id']: img for img in coco['images']}
        assert list(images) == list(range(1, len(images) + 1))
        order = [(img['video_id'], img['frame_id']) for img in coco['images']]
        assert order == sorted(order) and len(set(order)) == len(order)
        for img in coco['images']:
            video = coco['videos'][img['video_id'] - 1]['name']
            assert img['file_name'] == f'{video}/{img["frame_id"]:06d}.JPEG'
            assert (Path(paths['img_root']) / img['file_name']).is_file()
            assert (img['height'], img['width']) == (128, 128)
            assert img['is_vid_train_frame'] is (split == 'train')
            assert img['degradation'] in ('none', ) + DEGRADATIONS
            assert img['degraded'] is (img['degradation'] != 'none')
        assert [a['id'] for a in coco['annotations']] == list(
            range(1, len(coco['annotations']) + 1))
        for ann in coco['annotations']:
            img = images[ann['image_id']]
            x, y, w, h = ann['bbox']
            assert all(isinstance(v, float) and v.is_integer() for v in ann['bbox'])
            assert 0 <= x and 0 <= y and w > 0 and h > 0
            assert x + w <= img['width'] and y + h <= img['height']
            assert ann['area'] == w * h
            assert ann['video_id'] == img['video_id'] and ann['iscrowd'] == 0
            assert ann['occluded'] in (0, 1) and ann['generated'] == 0
            instance_videos[split, ann['instance_id']].add(ann['video_id'])
    assert all(len(videos) == 1 for videos in instance_videos.values())


def test_xml_agrees_with_json(small):
    _, paths = small
    for split in ('train', 'val'):
        coco = load(paths[split])
        by_image = defaultdict(list)
        for ann in coco['annotations']:
            by_image[ann['image_id']].append(ann)
        track_of_instance = {}
        for img in coco['images']:
            xml_path = Path(paths['xml_root']) / img['file_name'].replace('.JPEG', '.xml')
            root = ET.parse(xml_path).getroot()
            assert root.findtext('folder') == img['file_name'].split('/')[1]
            assert root.findtext('filename') == f'{img["frame_id"]:06d}'
            assert root.findtext('source/database') == 'ToyVID'
            assert int(root.findtext('size/width')) == img['width']
            assert int(root.findtext('size/height')) == img['height']
            objects = root.findall('object')
            anns = by_image[img['id']]
            assert len(objects) == len(anns)
            for obj, ann in zip(objects, anns):
                assert obj.findtext('name') == TOY_VID_CLASSES[ann['category_id'] - 1]
                corner = {k: int(obj.findtext(f'bndbox/{k}'))
                          for k in ('xmin', 'ymin', 'xmax', 'ymax')}
                x, y, w, h = ann['bbox']
                assert (corner['xmin'], corner['ymin']) == (x, y)
                assert (corner['xmax'] - corner['xmin'], corner['ymax'] - corner['ymin']) == (w, h)
                assert int(obj.findtext('occluded')) == ann['occluded']
                assert obj.findtext('generated') == '0'
                track = (img['video_id'], obj.findtext('trackid'))
                assert track_of_instance.setdefault(ann['instance_id'], track) == track
        # One track per instance and one instance per track.
        assert len(set(track_of_instance.values())) == len(track_of_instance)


def test_frame_lists_hold_every_train_frame_and_every_val_video(small):
    root, paths = small
    train = (root / 'ImageSets' / 'VID_train_15frames.txt').read_text().split('\n')[:-1]
    assert train == [f'{img["file_name"].rsplit("/", 1)[0]} 1 {img["frame_id"]} 8'
                     for img in load(paths['train'])['images']]
    val = (root / 'ImageSets' / 'VID_val_videos.txt').read_text().split('\n')[:-1]
    assert val == [f'{v["name"]} 1 0 8' for v in load(paths['val'])['videos']]


def test_converting_the_folder_reproduces_the_json(small, tmp_path):
    root, paths = small
    converter = load_tool('tools/dataset_converters/imagenet_vid_to_coco.py')
    written = converter.convert_ilsvrc(str(root), str(tmp_path),
                                       converter.load_categories(paths['train']))
    image_keys = ('id', 'video_id', 'frame_id', 'file_name', 'height', 'width',
                  'is_vid_train_frame')
    ann_keys = ('id', 'video_id', 'image_id', 'category_id', 'instance_id', 'bbox', 'area',
                'iscrowd', 'occluded', 'generated')
    for split in ('train', 'val'):
        ours, theirs = load(paths[split]), load(written[split])
        assert [(c['id'], c['name']) for c in theirs['categories']] == \
            [(c['id'], c['name']) for c in ours['categories']]
        assert theirs['videos'] == ours['videos']
        assert [[img[k] for k in image_keys] for img in theirs['images']] == \
            [[img[k] for k in image_keys] for img in ours['images']]
        assert [[ann[k] for k in ann_keys] for ann in theirs['annotations']] == \
            [[ann[k] for k in ann_keys] for ann in ours['annotations']]


def test_the_generic_vid_dataset_reads_it(small):
    _, paths = small
    dataset = CocoVIDDataset(ann_file=paths['val'], data_prefix=dict(img_path=paths['img_root']),
                             pipeline=[], test_mode=True)
    assert dataset.metainfo['classes'] == TOY_VID_CLASSES
    assert len(dataset) == SMALL['num_videos'][1]
    video = dataset.get_video_info(0)
    assert [f['frame_id'] for f in video['images']] == list(range(SMALL['num_frames']))
    assert Path(video['images'][0]['img_path']).is_file()


def test_cli_writes_a_dataset_and_refuses_to_overwrite(tmp_path):
    cli = load_tool('tools/dataset_converters/make_toy_vid.py')
    cli.main([str(tmp_path), '--num-videos', '1', '1', '--num-frames', '3', '--size', '160',
              '--seed', '7'])
    coco = load(tmp_path / 'annotations' / 'toy_vid_val.json')
    assert len(coco['images']) == 3 and coco['images'][0]['width'] == 160
    assert coco['info'] == dict(description='ToyVID', seed=7, num_frames=3, size=160)
    assert cv2.imread(str(tmp_path / 'Data' / 'VID' / coco['images'][0]['file_name'])).shape \
        == (160, 160, 3)
    with pytest.raises(FileExistsError):
        cli.main([str(tmp_path)])


# ---------------------------------------------------- the default val split's content
def test_default_val_split_fills_every_evaluation_bucket(default_val):
    _, coco = default_val
    anns = coco['annotations']
    assert {TOY_VID_CLASSES[a['category_id'] - 1] for a in anns} == set(TOY_VID_CLASSES)
    areas = Counter('small' if a['area'] < 32 ** 2 else 'large' if a['area'] > 96 ** 2
                    else 'medium' for a in anns)
    assert all(areas[k] >= 0.05 * len(anns) for k in ('small', 'medium', 'large')), areas
    speeds = Counter(speed_bin(v) for v in motion_ious(coco['images'], anns).values())
    assert all(speeds[k] >= 0.1 * len(anns) for k in SPEED_BINS), speeds
    assert {img['degradation'] for img in coco['images']} == {'none'} | set(DEGRADATIONS)
    assert sum(a['occluded'] for a in anns) > 0
    # Objects enter and leave: some tracks miss some frames.
    frames_per_instance = Counter(a['instance_id'] for a in anns)
    assert min(frames_per_instance.values()) < 20


def test_degraded_frames_come_in_short_bursts_at_the_intended_rate(default_val):
    _, coco = default_val
    videos = defaultdict(list)
    for img in coco['images']:
        videos[img['video_id']].append(img['degraded'])
    # A burst of mean length 2 after a geometric wait of mean (1 - p) / p clean frames:
    # 2 / (2 + 4) = 1/3 of the frames at p = 0.2, a little less where videos cut bursts.
    fraction = np.mean([d for flags in videos.values() for d in flags])
    assert 0.2 < fraction < 0.4
    runs = Counter(len(run) for flags in videos.values()
                   for run in ''.join('x' if d else ' ' for d in flags).split())
    assert all(runs[n] > 0 for n in range(1, MAX_BURST_LEN + 1))
    # Longer runs only where bursts happen to follow each other.
    assert sum(runs[n] for n in range(1, MAX_BURST_LEN + 1)) >= 0.8 * sum(runs.values())
    sharp_past = [not all(flags[max(t - 4, 0):t])
                  for flags in videos.values() for t, d in enumerate(flags) if d]
    assert 0.75 < np.mean(sharp_past) < 1.0  # most have a clean frame among the 4 before


def test_blur_defocus_and_noise_remove_fine_detail_on_objects(default_val):
    paths, coco = default_val
    by_image = defaultdict(list)
    for ann in coco['annotations']:
        if ann['bbox'][2] >= 8 and ann['bbox'][3] >= 8:
            by_image[ann['image_id']].append(ann['bbox'])
    # Mean squared 1-px Laplacian inside object boxes, per video and frame kind.
    energy = defaultdict(lambda: defaultdict(list))
    for img in coco['images']:
        gray = cv2.cvtColor(read_rgb(paths, img), cv2.COLOR_RGB2GRAY).astype(np.float32)
        laplacian = cv2.Laplacian(gray, cv2.CV_32F, ksize=1)
        for x, y, w, h in by_image[img['id']]:
            crop = laplacian[int(y):int(y + h), int(x):int(x + w)]
            energy[img['video_id']][img['degradation']].append(float((crop ** 2).mean()))
    ratios = defaultdict(list)
    for kinds in energy.values():
        for kind in ('motion_blur', 'defocus', 'noise'):
            if kinds['none'] and kinds[kind]:
                ratios[kind].append(np.median(kinds[kind]) / np.median(kinds['none']))
    for kind in ('motion_blur', 'defocus', 'noise'):
        assert ratios[kind] and max(ratios[kind]) < 1.0, (kind, ratios[kind])
        assert np.median(ratios[kind]) < 0.2, (kind, ratios[kind])


def test_occluder_frames_hide_parts_of_objects(default_val):
    _, coco = default_val
    kind = {img['id']: img['degradation'] for img in coco['images']}
    occluded = defaultdict(list)
    for ann in coco['annotations']:
        occluded[kind[ann['image_id']]].append(ann['occluded'])
    assert np.mean(occluded['occluder']) > np.mean(occluded['none']) + 0.2


def test_every_texture_has_the_same_mean_ink():
    # So that a blurred object keeps the same average colour whatever its class.
    v, u = np.mgrid[-200:200, -200:200].astype(np.float32) + 0.5
    for label, name in enumerate(TOY_VID_CLASSES):
        for period in (3.5, 5.0, 6.5):
            inst = toy_vid._Instance(
                label=label, track_id=0, cx=None, cy=None, half=None, angle=None, period=None,
                texture_angle=0.3, paper=None, ink=None)
            assert abs(toy_vid._texture_ink(inst, u, v, period).mean() - 0.5) < 0.01, name
