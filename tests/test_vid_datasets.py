"""CocoVIDDataset / ImagenetVIDDataset: frame order, frame-id errors, the key-frame protocol,
test-mode indexing for TrackImgSampler, DET stills, and VID + DET through ConcatDataset."""
import json

import pytest
from mmengine.registry import DefaultScope

import ssga_mmdet  # noqa: F401  (registers the modules)
from mmdet.datasets.samplers import TrackImgSampler
from mmdet.registry import DATASETS
from ssga_mmdet.datasets import IMAGENET_VID_CLASSES, CocoVIDDataset, ImagenetVIDDataset


@pytest.fixture(autouse=True)
def mmdet_scope():
    # Pipelines inside datasets are built from mmengine's registry; configs reach mmdet's
    # (and so ssga_mmdet's) transforms through default_scope='mmdet'.
    with DefaultScope.overwrite_default_scope('mmdet'):
        yield


def image(img_id, video_id, frame_id, **extra):
    """A json image; ``video_id=None`` makes a DET still (no video_id, no frame_id)."""
    info = dict(id=img_id, file_name=f'det/{img_id}.jpg', height=40, width=60)
    if video_id is not None:
        info.update(video_id=video_id, frame_id=frame_id,
                    file_name=f'v{video_id}/{frame_id:06d}.jpg')
    info.update(extra)
    return info


def box(ann_id, img_id, category_id=1, **extra):
    ann = dict(id=ann_id, image_id=img_id, category_id=category_id, bbox=[1, 2, 10, 8],
               area=80, iscrowd=0)
    ann.update(extra)
    return ann


def write(tmp_path, images, annotations, categories=None, name='ann.json'):
    categories = categories or [dict(id=1, name='a'), dict(id=2, name='b')]
    path = tmp_path / name
    path.write_text(json.dumps(dict(categories=categories, videos=[], images=images,
                                    annotations=annotations)))
    return str(path)


def build(ann_file, **kwargs):
    return CocoVIDDataset(ann_file=ann_file, pipeline=[], **kwargs)


def test_frames_sorted_by_frame_id_not_image_id(tmp_path):
    # Image ids run against the frame order.
    images = [image(10 + i, 1, f) for i, f in enumerate([3, 0, 2, 1])]
    ds = build(write(tmp_path, images, [box(i, 10 + i) for i in range(4)]), test_mode=True)
    video = ds.get_video_info(0)
    assert [f['frame_id'] for f in video['images']] == [0, 1, 2, 3]
    assert [f['img_id'] for f in video['images']] == [11, 13, 12, 10]
    assert video['video_length'] == 4


def test_repeated_frame_id_is_an_error_naming_file_video_and_frame(tmp_path):
    images = [image(1, 5, 0), image(2, 5, 3), image(3, 5, 3), image(4, 5, 1), image(5, 5, 2)]
    ann_file = write(tmp_path, images, [])
    with pytest.raises(ValueError, match=r'ann\.json: video 5 has repeated frame_id 3'):
        build(ann_file)


def test_frame_gap_is_an_error_unless_allowed(tmp_path):
    images = [image(1, 2, 0), image(2, 2, 1), image(3, 2, 4)]
    ann_file = write(tmp_path, images, [box(1, 1), box(2, 2), box(3, 3)])
    with pytest.raises(ValueError, match=r'ann\.json: video 2 has no frame_id 2 \(2 missing'):
        build(ann_file)
    ds = build(ann_file, allow_frame_gaps=True)
    assert [f['frame_id'] for f in ds.get_video_info(0)['images']] == [0, 1, 4]


def test_video_image_without_frame_id_is_an_error(tmp_path):
    bad = dict(id=1, video_id=1, file_name='x.jpg', height=40, width=60)
    with pytest.raises(ValueError, match=r'ann\.json: image 1 of video 1 has no frame_id'):
        build(write(tmp_path, [bad], []))


def test_repeated_image_id_is_an_error(tmp_path):
    ann_file = write(tmp_path, [image(1, 1, 0), image(1, 1, 1)], [])
    with pytest.raises(ValueError, match=r'ann\.json: repeated image ids \[1\]'):
        build(ann_file)


def test_key_frames_follow_is_vid_train_frame(tmp_path):
    images = [image(i + 1, 1, i, is_vid_train_frame=i in (1, 4)) for i in range(6)]
    images += [image(i + 11, 2, i, is_vid_train_frame=i == 2) for i in range(3)]
    anns = [box(img['id'], img['id']) for img in images]
    ds = build(write(tmp_path, images, anns))
    assert len(ds) == 3
    keys = [(ds.get_data_info(i)['video_id'], ds.get_data_info(i)['key_frame_id'])
            for i in range(len(ds))]
    assert keys == [(1, 1), (1, 4), (2, 2)]
    # Non-key frames stay in the video as references.
    assert ds.get_data_info(0)['video_length'] == 6
    assert ds.num_videos == 2 and ds.num_all_imgs == 9


def test_without_the_field_key_frames_are_the_annotated_frames(tmp_path):
    images = [image(i + 1, 1, i) for i in range(5)]
    anns = [box(1, 2), box(2, 4), box(3, 5, category_id=9)]  # category 9 is not a class
    ann_file = write(tmp_path, images, anns)
    ds = build(ann_file)
    assert [ds.get_data_info(i)['key_frame_id'] for i in range(len(ds))] == [1, 3]
    assert ds.get_cat_ids(1) == [0]
    everything = build(ann_file, filter_cfg=dict(filter_empty_gt=False))
    assert len(everything) == 5
    too_small = build(ann_file, filter_cfg=dict(filter_empty_gt=False, min_size=41))
    assert len(too_small) == 0


def test_training_rejects_tuple_indices(tmp_path):
    ds = build(write(tmp_path, [image(1, 1, 0)], [box(1, 1)]))
    with pytest.raises(TypeError, match='TrackImgSampler is for test mode'):
        ds[(0, 0)]
    with pytest.raises(IndexError, match='use DefaultSampler'):
        ds.get_len_per_video(1)


def test_test_mode_serves_track_img_sampler_frame_by_frame(tmp_path):
    images = [image(i + 1, 1, f) for i, f in enumerate([2, 0, 1])]
    images += [image(9, 4, 0), image(8, 4, 1)]
    ds = build(write(tmp_path, images, []), test_mode=True)
    assert len(ds) == 2  # videos
    sampler = TrackImgSampler(ds, seed=0)
    pairs = list(sampler)
    assert pairs == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1)]
    frames = [ds[pair] for pair in pairs]
    assert [(f['video_id'][0], f['frame_id'][0], f['img_id'][0]) for f in frames] == [
        (1, 0, 2), (1, 1, 3), (1, 2, 1), (4, 0, 9), (4, 1, 8)]
    assert all(f['ori_video_length'][0] == n for f, n in zip(frames, [3, 3, 3, 2, 2]))


def test_det_images_become_one_frame_videos_with_fresh_ids(tmp_path):
    images = [image(1, 7, 0), image(2, None, None), image(3, None, None)]
    ds = build(write(tmp_path, images, [box(1, 1), box(2, 2), box(3, 3)]))
    videos = [ds.get_video_info(v) for v in range(ds.num_videos)]
    assert [v['video_id'] for v in videos] == [7, 8, 9]
    assert [v['video_length'] for v in videos] == [1, 1, 1]
    assert videos[1]['images'][0]['frame_id'] == 0
    assert len(ds) == 3


def test_frame_info_fields(tmp_path):
    images = [image(1, 1, 0, degraded=True, degradation='motion_blur')]
    anns = [box(1, 1, instance_id=0), box(2, 1, category_id=2, iscrowd=1),
            box(3, 1, category_id=2)]
    ds = build(write(tmp_path, images, anns), data_prefix=dict(img_path='root'))
    frame = ds.get_data_info(0)['images'][0]
    assert frame['degraded'] is True and frame['degradation'] == 'motion_blur'
    assert frame['img_path'] == 'root/v1/000000.jpg' and frame['img_id'] == 1
    assert frame['instances'] == [
        dict(bbox=[1, 2, 11, 10], bbox_label=0, ignore_flag=0, instance_id=0),
        dict(bbox=[1, 2, 11, 10], bbox_label=1, ignore_flag=1, instance_id=-2),
        dict(bbox=[1, 2, 11, 10], bbox_label=1, ignore_flag=0, instance_id=-3)]


def test_classes_from_the_file_in_category_id_order(tmp_path):
    cats = [dict(id=5, name='zeta'), dict(id=2, name='beta')]
    ann_file = write(tmp_path, [image(1, 1, 0)], [box(1, 1, category_id=5)], cats)
    ds = build(ann_file)
    assert ds.metainfo['classes'] == ('beta', 'zeta')
    assert ds.get_cat_ids(0) == [1]


def test_metainfo_classes_are_matched_by_name(tmp_path):
    cats = [dict(id=1, name='a'), dict(id=2, name='b')]
    ann_file = write(tmp_path, [image(1, 1, 0)], [box(1, 1, category_id=1)], cats)
    ds = build(ann_file, metainfo=dict(classes=('b', 'a')))
    assert ds.get_cat_ids(0) == [1]  # 'a' is label 1 in this class order
    with pytest.raises(ValueError, match=r"ann\.json: classes \['c'\]"):
        build(ann_file, metainfo=dict(classes=('a', 'c')))


def test_imagenet_vid_metainfo():
    meta = ImagenetVIDDataset.METAINFO
    assert len(meta['classes']) == len(meta['wnids']) == len(meta['palette']) == 30
    assert meta['classes'][:3] == ('airplane', 'antelope', 'bear')
    assert meta['classes'][-1] == 'zebra' and meta['wnids'][-1] == 'n02391049'
    assert dict(zip(meta['classes'], meta['wnids']))['domestic_cat'] == 'n02121808'
    assert len(set(meta['palette'])) == 30


def test_vid_plus_det_through_concat_dataset(tmp_path):
    cats = [dict(id=i, name=name, encode_name=wnid)
            for i, (wnid, name) in enumerate(IMAGENET_VID_CLASSES, 1)]
    vid_images = [image(i + 1, 1, i, is_vid_train_frame=i in (0, 2)) for i in range(3)]
    vid = write(tmp_path, vid_images, [box(i + 1, i + 1, category_id=3) for i in range(3)],
                cats, name='vid.json')
    det_images = [image(1, None, None), image(2, None, None), image(3, None, None)]
    det = write(tmp_path, det_images, [box(1, 1, category_id=30), box(2, 3, category_id=7)],
                cats, name='det.json')
    pipeline = [dict(type='PastRefFrameSample', num_ref_frames=2, frame_range=2,
                     sampling='nearest')]
    concat = DATASETS.build(dict(type='ConcatDataset', datasets=[
        dict(type='ImagenetVIDDataset', ann_file=vid, pipeline=pipeline),
        dict(type='ImagenetVIDDataset', ann_file=det, pipeline=pipeline)]))
    assert len(concat) == 2 + 2  # two VID key frames, two DET images with objects
    samples = [concat[i] for i in range(len(concat))]
    assert [s['img_id'] for s in samples] == [[1, 1, 1], [3, 1, 2], [1, 1, 1], [3, 3, 3]]
    assert samples[2]['instances'][0][0]['bbox_label'] == 29  # zebra
    assert concat.metainfo['classes'][29] == 'zebra'
