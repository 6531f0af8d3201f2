"""The ImageNet VID / KITTI-MOTS converters and the COCO-VID checker, on fixtures written
into tmp_path and checked field by field."""
import copy
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils

from ssga_mmdet.datasets import CocoVIDDataset, check_vid_annotations

sys.path.insert(0, str(Path(__file__).parent))
from tool_loading import load_tool  # noqa: E402

REPO = Path(__file__).resolve().parents[1]




vid_tool = load_tool('tools/dataset_converters/imagenet_vid_to_coco.py')
mots_tool = load_tool('tools/dataset_converters/kitti_mots_to_coco.py')
check_tool = load_tool('tools/misc/check_vid_annotations.py')

AIRPLANE, BEAR, OTHER = 'n02691156', 'n02131653', 'n99999999'


# ------------------------------------------------------------ ILSVRC fixtures
def obj_xml(name, box, trackid=None, occluded=None, generated=None):
    fields = [f'<name>{name}</name>'] if name is not None else []
    if trackid is not None:
        fields.insert(0, f'<trackid>{trackid}</trackid>')
    xmin, ymin, xmax, ymax = box
    fields.append(f'<bndbox><xmax>{xmax}</xmax><xmin>{xmin}</xmin><ymax>{ymax}</ymax>'
                  f'<ymin>{ymin}</ymin></bndbox>')
    if occluded is not None:
        fields.append(f'<occluded>{occluded}</occluded><generated>{generated}</generated>')
    return f'<object>{"".join(fields)}</object>'


def write_xml(path, objects, width=64, height=48):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f'<annotation><size><width>{width}</width><height>{height}</height>'
                    f'</size>{"".join(objects)}</annotation>')


def make_ilsvrc(root, train_frames=20):
    """train: one video of ``train_frames`` frames (an airplane with trackid 0 in every frame,
    a bear (trackid 1) in frame 1, an unknown class everywhere); val: one video of 2 frames
    with a bear; DET: one image with an airplane and an unknown
    object, one with only the unknown."""
    vid_ann = root / 'Annotations' / 'VID'
    train_video = vid_ann / 'train' / 'ILSVRC2015_VID_train_0000' / 'ILSVRC2015_train_00000000'
    for f in range(train_frames):
        objects = [obj_xml(AIRPLANE, (f, 2, f + 10, 22), 0, 0, 0),
                   obj_xml(OTHER, (0, 0, 5, 5), 2, 0, 0)]
        if f == 1:
            objects.append(obj_xml(BEAR, (30, 10, 50, 40), 1, 1, 1))
        write_xml(train_video / f'{f:06d}.xml', objects)
    for f in range(2):
        write_xml(vid_ann / 'val' / 'ILSVRC2015_val_00000000' / f'{f:06d}.xml',
                  [obj_xml(BEAR, (1, 1, 9, 7), 0, 0, 0)], width=32, height=24)
    det = root / 'Annotations' / 'DET' / 'train' / 'ILSVRC2013_train' / AIRPLANE
    write_xml(det / f'{AIRPLANE}_1.xml', [obj_xml(AIRPLANE, (3, 4, 13, 24)),
                                         obj_xml(OTHER, (0, 0, 2, 2))])
    write_xml(det / f'{AIRPLANE}_2.xml', [obj_xml(OTHER, (0, 0, 2, 2))])


def test_even_train_frames_reproduce_fgfa_list():
    # Values from FGFA's VID_train_15frames.txt for videos of 300, 48, 26 and 1749 frames.
    assert vid_tool.even_train_frames(300) == list(range(10, 300, 20))
    assert vid_tool.even_train_frames(48) == [1, 4, 8, 11, 14, 17, 20, 24, 27, 30, 33, 36,
                                              40, 43, 46]
    assert vid_tool.even_train_frames(26)[:12] == [0, 2, 4, 6, 7, 9, 11, 13, 14, 16, 18, 19]
    assert vid_tool.even_train_frames(1749)[:4] == [58, 174, 291, 408]
    assert vid_tool.even_train_frames(5) == [0, 1, 2, 3, 4]


def test_imagenet_vid_train_split_field_by_field(tmp_path):
    make_ilsvrc(tmp_path)
    data = vid_tool.convert_vid_split(str(tmp_path), 'train', vid_tool.default_categories())
    assert data['categories'][0] == dict(id=1, name='airplane', encode_name=AIRPLANE)
    assert len(data['categories']) == 30
    assert data['videos'] == [dict(id=1, name='train/ILSVRC2015_VID_train_0000/'
                                               'ILSVRC2015_train_00000000')]
    assert len(data['images']) == 20
    assert data['images'][1] == dict(
        id=2, video_id=1, frame_id=1,
        file_name='train/ILSVRC2015_VID_train_0000/ILSVRC2015_train_00000000/000001.JPEG',
        height=48, width=64, is_vid_train_frame=False)
    train_frames = [img['frame_id'] for img in data['images'] if img['is_vid_train_frame']]
    assert train_frames == [0, 2, 3, 4, 6, 7, 8, 10, 11, 12, 14, 15, 16, 18, 19]
    anns = data['annotations']
    assert len(anns) == 21  # 20 airplanes + 1 bear; the unknown class is dropped
    assert anns[0] == dict(id=1, image_id=1, category_id=1, instance_id=1, bbox=[0, 2, 10, 20],
                           area=200, iscrowd=0, video_id=1, occluded=False, generated=False)
    bear = anns[2]
    assert (bear['image_id'], bear['category_id'], bear['instance_id']) == (2, 3, 2)
    assert bear['bbox'] == [30, 10, 20, 30] and bear['area'] == 600
    assert bear['occluded'] is True and bear['generated'] is True
    assert {a['instance_id'] for a in anns if a['category_id'] == 1} == {1}


def test_cli_writes_the_files_that_pass_the_checker_and_load(tmp_path):
    make_ilsvrc(tmp_path / 'ILSVRC')
    out = tmp_path / 'out'
    vid_tool.main([str(tmp_path / 'ILSVRC'), '-o', str(out)])
    assert sorted(p.name for p in out.iterdir()) == [
        'imagenet_det_30cls.json', 'imagenet_vid_train.json',
        'imagenet_vid_train_15frames.json', 'imagenet_vid_val.json']
    for name in ('imagenet_det_30cls.json', 'imagenet_vid_train.json',
                 'imagenet_vid_val.json'):
        assert check_tool.main([str(out / name)]) == 0
    frames = json.loads((out / 'imagenet_vid_train_15frames.json').read_text())
    full = json.loads((out / 'imagenet_vid_train.json').read_text())
    assert [im for im in full['images'] if im['is_vid_train_frame']] == frames['images']
    kept = {im['id'] for im in frames['images']}
    assert frames['annotations'] == [a for a in full['annotations'] if a['image_id'] in kept]
    assert len(frames['images']) == 15 < len(full['images'])
    val = json.loads((out / 'imagenet_vid_val.json').read_text())
    assert [a['instance_id'] for a in val['annotations']] == [1, 1]
    assert not any(img['is_vid_train_frame'] for img in val['images'])
    det = json.loads((out / 'imagenet_det_30cls.json').read_text())
    # Without DET_train_30classes.txt, only images holding one of the classes are kept.
    assert det['images'] == [dict(id=1, file_name=f'train/ILSVRC2013_train/{AIRPLANE}/'
                                                  f'{AIRPLANE}_1.JPEG', height=48, width=64)]
    assert det['annotations'] == [dict(id=1, image_id=1, category_id=1, instance_id=1,
                                       bbox=[3, 4, 10, 20], area=200, iscrowd=0)]
    train = CocoVIDDataset(ann_file=str(out / 'imagenet_vid_train.json'), pipeline=[])
    assert len(train) == 15  # the FGFA key frames
    assert train.metainfo['classes'][0] == 'airplane'


def test_split_lists_are_used_when_present(tmp_path):
    make_ilsvrc(tmp_path, train_frames=4)
    sets = tmp_path / 'ImageSets'
    sets.mkdir()
    video = 'train/ILSVRC2015_VID_train_0000/ILSVRC2015_train_00000000'
    (sets / 'VID_train_15frames.txt').write_text(f'{video} 1 1 4\n{video} 1 3 4\n')
    (sets / 'VID_val_videos.txt').write_text('val/ILSVRC2015_val_00000000 1 0 2\n')
    det_names = [f'train/ILSVRC2013_train/{AIRPLANE}/{AIRPLANE}_{i}' for i in (2, 1, 2)]
    (sets / 'DET_train_30classes.txt').write_text(''.join(f'{n} 1\n' for n in det_names))
    train = vid_tool.convert_vid_split(str(tmp_path), 'train', vid_tool.default_categories())
    assert [img['is_vid_train_frame'] for img in train['images']] == [False, True, False, True]
    val = vid_tool.convert_vid_split(str(tmp_path), 'val', vid_tool.default_categories())
    assert len(val['images']) == 2
    det = vid_tool.convert_det(str(tmp_path), vid_tool.default_categories())
    # Listed images are kept (once each, list order) even without objects of the classes.
    assert [img['file_name'] for img in det['images']] == [f'{n}.JPEG' for n in det_names[:2]]
    assert [a['image_id'] for a in det['annotations']] == [2]


def test_listed_frame_without_xml_is_an_error(tmp_path):
    make_ilsvrc(tmp_path, train_frames=2)
    (tmp_path / 'ImageSets').mkdir()
    video = 'train/ILSVRC2015_VID_train_0000/ILSVRC2015_train_00000000'
    (tmp_path / 'ImageSets' / 'VID_train_15frames.txt').write_text(f'{video} 1 0 3\n')
    with pytest.raises(FileNotFoundError, match=r'000002\.xml: missing annotation of frame 2'):
        vid_tool.convert_vid_split(str(tmp_path), 'train', vid_tool.default_categories())


@pytest.mark.parametrize('objects, message', [
    ([obj_xml(AIRPLANE, (1, 2, 3, 4), None, 0, 0)], 'missing <trackid>'),
    ([obj_xml(None, (1, 2, 3, 4), 0, 0, 0)], 'missing <name>'),
    ([obj_xml(AIRPLANE, ('a', 2, 3, 4), 0, 0, 0)], "<bndbox/xmin> is not a number: 'a'"),
    ([obj_xml(AIRPLANE, (5, 2, 3, 4), 0, 0, 0)], 'inverted <bndbox>'),
    ([obj_xml(AIRPLANE, (1, 2, 3, 4), 0, 2, 0)], '<occluded> must be 0 or 1'),
    ([obj_xml(AIRPLANE, (1, 2, 3, 4), 0)], 'missing <occluded>'),
])
def test_malformed_xml_names_file_and_field(tmp_path, objects, message):
    path = tmp_path / 'Annotations' / 'VID' / 'val' / 'v' / '000000.xml'
    write_xml(path, objects)
    with pytest.raises(ValueError) as error:
        vid_tool.convert_vid_split(str(tmp_path), 'val', vid_tool.default_categories())
    assert str(path) in str(error.value) and message in str(error.value)


def test_missing_size_and_broken_xml(tmp_path):
    path = tmp_path / 'a.xml'
    path.write_text('<annotation><size><width>4</width></size></annotation>')
    with pytest.raises(ValueError, match=r'a\.xml: missing <size/height>'):
        vid_tool.parse_xml(str(path), {AIRPLANE}, video=True)
    path.write_text('<annotation><size>')
    with pytest.raises(ValueError, match=r'a\.xml: not valid XML'):
        vid_tool.parse_xml(str(path), {AIRPLANE}, video=True)


def test_own_classes_file_converts_a_toy_folder(tmp_path):
    for f in range(3):
        write_xml(tmp_path / 'toy' / 'Annotations' / 'VID' / 'train' / 'vid0' / f'{f:06d}.xml',
                  [obj_xml('disc_stripes', (1, 1, 11, 11), 4, 0, 0),
                   obj_xml('disc_dots', (20, 20, 30, 25), 5, 0, 0)])
    classes = tmp_path / 'classes.json'
    classes.write_text(json.dumps(dict(categories=[dict(id=1, name='disc_dots'),
                                                   dict(id=2, name='disc_stripes')])))
    vid_tool.main([str(tmp_path / 'toy'), '-o', str(tmp_path / 'out'), '--classes',
                   str(classes)])
    data = json.loads((tmp_path / 'out' / 'imagenet_vid_train.json').read_text())
    assert data['categories'] == [dict(id=1, name='disc_dots', encode_name='disc_dots'),
                                  dict(id=2, name='disc_stripes', encode_name='disc_stripes')]
    assert [(a['category_id'], a['instance_id']) for a in data['annotations'][:2]] == [
        (2, 1), (1, 2)]
    assert not (tmp_path / 'out' / 'imagenet_det_30cls.json').exists()
    bad = tmp_path / 'bad.json'
    bad.write_text(json.dumps([dict(name='a'), dict(name='a')]))
    with pytest.raises(ValueError, match=r'bad\.json: repeated category name'):
        vid_tool.load_categories(str(bad))


# --------------------------------------------------------------- KITTI-MOTS
def rle_string(mask):
    return mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))['counts'].decode()


def make_kitti(root, seqs=('0000', '0001'), num_frames=3, height=10, width=12):
    car = np.zeros((height, width), np.uint8)
    car[2:6, 3:8] = 1  # rows 2..5, columns 3..7
    walker = np.zeros((height, width), np.uint8)
    walker[0:10, 10:12] = 1
    ignore = np.zeros((height, width), np.uint8)
    ignore[8:10, 0:3] = 1
    (root / 'txt').mkdir(parents=True)
    for seq in seqs:
        (root / 'img' / seq).mkdir(parents=True)
        for f in range(num_frames):
            cv2.imwrite(str(root / 'img' / seq / f'{f:06d}.png'),
                        np.zeros((height, width, 3), np.uint8))
        lines = [f'0 1001 1 {height} {width} {rle_string(car)}',
                 f'0 10000 10 {height} {width} {rle_string(ignore)}',
                 f'1 2005 2 {height} {width} {rle_string(walker)}',
                 f'1 1001 1 {height} {width} {rle_string(car)}']
        (root / 'txt' / f'{seq}.txt').write_text('\n'.join(lines) + '\n')
    return root / 'txt', root / 'img'


def test_kitti_mots_boxes_instances_and_ignore_regions(tmp_path):
    txt_dir, img_dir = make_kitti(tmp_path)
    data = mots_tool.convert_kitti_mots(str(txt_dir), str(img_dir))
    assert data['categories'] == [dict(id=1, name='car'), dict(id=2, name='pedestrian')]
    assert data['videos'] == [dict(id=1, name='0000'), dict(id=2, name='0001')]
    assert len(data['images']) == 6  # frame 2 has no objects but is kept
    assert data['images'][2] == dict(id=3, video_id=1, frame_id=2, file_name='0000/000002.png',
                                     height=10, width=12)
    car = data['annotations'][0]
    assert car['bbox'] == [3.0, 2.0, 5.0, 4.0] and car['area'] == 20
    assert (car['category_id'], car['iscrowd'], car['instance_id'], car['image_id']) == (
        1, 0, 1, 1)
    assert mask_utils.decode(dict(car['segmentation'], counts=car['segmentation'][
        'counts'].encode())).sum() == 20
    crowd = data['annotations'][1:3]
    assert [(a['category_id'], a['iscrowd'], a['bbox']) for a in crowd] == [
        (1, 1, [0.0, 8.0, 3.0, 2.0]), (2, 1, [0.0, 8.0, 3.0, 2.0])]
    assert all('instance_id' not in a for a in crowd)
    by_video = [(a['video_id'], a['image_id'], a.get('instance_id'))
                for a in data['annotations'] if not a['iscrowd']]
    # Track 1001 keeps its id over time; the same object id in another sequence is new.
    assert by_video == [(1, 1, 1), (1, 2, 2), (1, 2, 1), (2, 4, 3), (2, 5, 4), (2, 5, 3)]
    assert data['annotations'][3]['bbox'] == [10.0, 0.0, 2.0, 10.0]
    assert check_vid_annotations(data).problems == []


def test_kitti_mots_cli_and_errors(tmp_path):
    txt_dir, img_dir = make_kitti(tmp_path, seqs=('0000', ))
    out = tmp_path / 'out' / 'mots.json'
    mots_tool.main([str(txt_dir), str(img_dir), '-o', str(out), '--seqs', '0000'])
    assert len(json.loads(out.read_text())['images']) == 3
    txt = txt_dir / '0000.txt'
    good = txt.read_text()
    for bad_line, message in [('0 3001 3 10 12 abc', 'unknown class_id 3'),
                              ('0 1001 1 10 13 abc', 'mask size 10x13 differs'),
                              ('7 1001 1 10 12 abc', 'frame 7 has no image'),
                              ('0 1001 1 10', 'expected "time_frame')]:
        txt.write_text(good + bad_line + '\n')
        with pytest.raises(ValueError, match=f'0000.txt:5: {message}'):
            mots_tool.convert_kitti_mots(str(txt_dir), str(img_dir))


# ------------------------------------------------------------------ checker
def sound_file():
    images = [dict(id=i + 1, video_id=1, frame_id=i, file_name=f'a/{i}.jpg', height=20,
                   width=30) for i in range(3)]
    images += [dict(id=4, video_id=2, frame_id=0, file_name='b/0.jpg', height=20, width=30),
               dict(id=5, file_name='det.jpg', height=20, width=30)]
    anns = [dict(id=i + 1, video_id=1, image_id=i + 1, category_id=1, instance_id=1,
                 bbox=[1, 1, 5, 5], area=25, iscrowd=0) for i in range(3)]
    anns += [dict(id=4, video_id=1, image_id=2, category_id=2, instance_id=2,
                  bbox=[10, 10, 20, 10], area=200, iscrowd=0),
             dict(id=5, video_id=2, image_id=4, category_id=1, instance_id=3,
                  bbox=[0, 0, 30, 20], area=600, iscrowd=0),
             dict(id=6, image_id=5, category_id=2, bbox=[2, 2, 3, 3], area=9, iscrowd=1)]
    return dict(categories=[dict(id=1, name='car'), dict(id=2, name='bus')],
                videos=[dict(id=1, name='a'), dict(id=2, name='b')], images=images,
                annotations=anns)


def test_checker_summary_of_a_sound_file(tmp_path, capsys):
    report = check_vid_annotations(sound_file())
    assert report.problems == []
    assert (report.num_videos, report.num_frames, report.num_single_images) == (2, 5, 1)
    car, bus = report.classes['car'], report.classes['bus']
    assert (car.videos, car.instances, car.boxes, car.crowd) == (2, 2, 4, 0)
    assert (bus.videos, bus.instances, bus.boxes, bus.crowd) == (2, 1, 1, 1)
    path = tmp_path / 'ok.json'
    path.write_text(json.dumps(sound_file()))
    assert check_tool.main([str(path)]) == 0
    printed = capsys.readouterr().out
    assert 'videos: 2   frames: 5' in printed and 'no problems found' in printed


def _edit(change):
    data = sound_file()
    change(data)
    return data


@pytest.mark.parametrize('change, message', [
    (lambda d: d['images'].append(dict(d['images'][0], frame_id=9)), 'image id 1 is used by'),
    (lambda d: d['annotations'].append(dict(d['annotations'][0])), 'annotation id 1 is used'),
    (lambda d: d['images'][1].update(frame_id=2), 'video 1 has repeated frame ids [2]'),
    (lambda d: d['images'][1].update(frame_id=5), 'video 1 has missing frame ids [1, 3, 4]'),
    (lambda d: d['images'][3].pop('frame_id'), 'image 4 of video 2 has no frame_id'),
    (lambda d: d['annotations'][0].update(bbox=[1, 1, 0, 5]), 'empty bbox [1, 1, 0, 5]'),
    (lambda d: d['annotations'][0].update(bbox=[28, 1, 5, 5]), 'outside the 30x20 image'),
    (lambda d: d['annotations'][0].update(bbox=[1, 1]), 'is not 4 numbers'),
    (lambda d: d['annotations'][0].update(category_id=7), 'unknown category id 7'),
    (lambda d: d['annotations'][4].update(instance_id=1), 'instance id 1 is reused across '
                                                          'videos [1, 2]'),
    (lambda d: d['annotations'][0].update(image_id=99), 'points at missing image 99'),
    (lambda d: d['annotations'][0].update(video_id=2), 'annotation 1 says video 2'),
    (lambda d: d['images'][3].update(video_id=3), 'image 4 refers to unknown video 3'),
])
def test_checker_catches_each_problem(tmp_path, change, message):
    data = _edit(change)
    problems = check_vid_annotations(data).problems
    assert any(message in p for p in problems), problems
    path = tmp_path / 'bad.json'
    path.write_text(json.dumps(data))
    assert check_tool.main([str(path)]) == 1


def test_checker_does_not_modify_its_input():
    data = sound_file()
    before = copy.deepcopy(data)
    check_vid_annotations(data)
    assert data == before
