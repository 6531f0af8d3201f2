"""PastRefFrameSample: past-only references, key frame first, stage order, padding, and the
full train pipeline down to a TrackDataSample."""
import json
import random

import cv2
import numpy as np
import pytest
from mmengine.dataset import DefaultSampler
from mmengine.registry import DefaultScope

import ssga_mmdet  # noqa: F401  (registers the modules)
from mmdet.registry import DATASETS, TRANSFORMS
from mmdet.structures import TrackDataSample
from ssga_mmdet.datasets import PastRefFrameSample


@pytest.fixture(autouse=True)
def mmdet_scope():
    # Pipelines inside datasets are built from mmengine's registry; configs reach mmdet's
    # (and so ssga_mmdet's) transforms through default_scope='mmdet'.
    with DefaultScope.overwrite_default_scope('mmdet'):
        yield


def video(num_frames, key, frame_ids=None):
    frame_ids = list(range(num_frames)) if frame_ids is None else frame_ids
    images = [dict(img_id=100 + f, frame_id=f, img_path=f'{f:06d}.png', instances=[])
              for f in frame_ids]
    return dict(video_id=7, video_length=len(images), images=images, key_frame_id=key)


def sampled_frame_ids(sampler, infos):
    return sampler(infos)['frame_id']


@pytest.mark.parametrize('sampling', ['nearest', 'random'])
@pytest.mark.parametrize('order, expected', [('descending', [5, 1, 2, 3, 4]),
                                             ('ascending', [5, 4, 3, 2, 1])])
def test_paper_example_orders(sampling, order, expected):
    # Key frame 5, references {1, 2, 3, 4}: the paper's sampling-function example.
    sampler = PastRefFrameSample(num_ref_frames=4, frame_range=4, sampling=sampling,
                                 order=order)
    results = sampler(video(8, key=5))
    assert results['frame_id'] == expected
    assert results['key_frame_flags'] == [True, False, False, False, False]
    assert results['img_id'] == [100 + f for f in expected]
    assert results['video_id'] == [7] * 5
    assert results['ori_video_length'] == [8] * 5


def test_nearest_takes_the_last_frames_of_a_wider_window():
    sampler = PastRefFrameSample(num_ref_frames=4, frame_range=8, sampling='nearest')
    assert sampled_frame_ids(sampler, video(20, key=10)) == [10, 6, 7, 8, 9]


def test_random_never_returns_a_future_or_out_of_window_frame():
    random.seed(0)
    sampler = PastRefFrameSample(num_ref_frames=4, frame_range=6, sampling='random',
                                 order='random')
    seen_sets = set()
    for _ in range(300):
        key = random.randrange(20)
        key_fid, *refs = sampled_frame_ids(sampler, video(20, key=key))
        assert key_fid == key
        real = [f for f in refs if f != key]
        assert all(key - 6 <= f < key for f in real), (key, refs)
        assert len(set(real)) == len(real)  # no reference drawn twice
        assert len(real) == min(4, key)  # padding only where the past is too short
        if key == 15:
            seen_sets.add(tuple(sorted(real)))
    assert len(seen_sets) > 1  # random sampling does vary within the window


@pytest.mark.parametrize('order, expected', [('descending', [1, 0, 1, 1, 1]),
                                             ('ascending', [1, 1, 1, 1, 0])])
def test_padding_at_video_start_counts_as_nearest(order, expected):
    sampler = PastRefFrameSample(num_ref_frames=4, frame_range=4, order=order)
    assert sampled_frame_ids(sampler, video(10, key=1)) == expected
    assert sampled_frame_ids(sampler, video(10, key=0)) == [0] * 5


def test_one_frame_video_is_padded_with_the_key_frame():
    sampler = PastRefFrameSample(num_ref_frames=4)
    det = dict(video_id=3, video_length=1, key_frame_id=0,
               images=[dict(img_id=9, img_path='det.jpg', instances=[])])
    results = sampler(det)
    assert results['img_id'] == [9] * 5
    assert results['key_frame_flags'] == [True] + [False] * 4


def test_uses_frame_ids_not_positions():
    # mmdet's BaseVideoDataset keeps image-id order: frames may come unsorted.
    sampler = PastRefFrameSample(num_ref_frames=2, frame_range=2, sampling='nearest')
    infos = video(5, key=0, frame_ids=[4, 0, 3, 1, 2])  # key = position 0 = frame 4
    assert sampled_frame_ids(sampler, infos) == [4, 2, 3]


def test_rejects_bad_arguments():
    with pytest.raises(ValueError, match='frame_range'):
        PastRefFrameSample(num_ref_frames=4, frame_range=3)
    with pytest.raises(ValueError, match='sampling'):
        PastRefFrameSample(sampling='uniform')
    with pytest.raises(ValueError, match='order'):
        PastRefFrameSample(order='backwards')
    with pytest.raises(ValueError, match='num_ref_frames'):
        PastRefFrameSample(num_ref_frames=0)


def test_is_registered():
    sampler = TRANSFORMS.build(dict(type='PastRefFrameSample', num_ref_frames=2,
                                    frame_range=3, sampling='nearest'))
    assert isinstance(sampler, PastRefFrameSample)


# ---------------------------------------------------------------- full pipeline
def write_tiny_video(tmp_path, num_frames=6, size=(48, 64)):
    """One video whose frame f is a flat image of grey level 20 * f + 10, one box each."""
    height, width = size
    images, anns = [], []
    for f in range(num_frames):
        name = f'vid/{f:06d}.png'
        (tmp_path / 'vid').mkdir(exist_ok=True)
        cv2.imwrite(str(tmp_path / name), np.full((height, width, 3), 20 * f + 10, np.uint8))
        images.append(dict(id=f + 1, video_id=1, frame_id=f, file_name=name, height=height,
                           width=width, degraded=f % 2 == 1))
        anns.append(dict(id=f + 1, video_id=1, image_id=f + 1, category_id=1, instance_id=1,
                         bbox=[4 + f, 8, 16, 20], area=320, iscrowd=0))
    ann_file = tmp_path / 'tiny.json'
    ann_file.write_text(json.dumps(dict(categories=[dict(id=1, name='thing')],
                                        videos=[dict(id=1, name='vid')], images=images,
                                        annotations=anns)))
    return str(ann_file)


def train_pipeline(flip_prob):
    return [
        dict(type='PastRefFrameSample', num_ref_frames=4, frame_range=4, sampling='nearest'),
        dict(type='TransformBroadcaster', share_random_params=True, transforms=[
            dict(type='LoadImageFromFile'),
            dict(type='LoadTrackAnnotations'),
            dict(type='RandomFlip', prob=flip_prob),
            dict(type='Resize', scale=(32, 24), keep_ratio=False),
        ]),
        dict(type='PackTrackInputs', meta_keys=('degraded', )),
    ]


def test_full_train_pipeline_packs_key_first(tmp_path):
    dataset = DATASETS.build(dict(type='CocoVIDDataset', ann_file=write_tiny_video(tmp_path),
                                  data_prefix=dict(img_path=str(tmp_path)),
                                  pipeline=train_pipeline(flip_prob=1.0)))
    assert len(dataset) == 6
    packed = dataset[5]  # key frame 5: references 1..4, descending
    inputs, sample = packed['inputs'], packed['data_samples']
    assert isinstance(sample, TrackDataSample)
    assert tuple(inputs.shape) == (5, 3, 24, 32)
    assert sample.key_frames_inds == [0] and sample.ref_frames_inds == [1, 2, 3, 4]
    frames = sample.video_data_samples
    assert [s.frame_id for s in frames] == [5, 1, 2, 3, 4]
    # The images really are those frames, in that order (grey level 20 * f + 10).
    assert inputs.float().mean(dim=(1, 2, 3)).tolist() == [110, 30, 50, 70, 90]
    assert [s.degraded for s in frames] == [True, True, False, True, False]
    assert all(s.flip for s in frames)
    # Key frame box [9, 8, 25, 28] in a 64x48 image, flipped, then scaled by 0.5.
    key_box = frames[0].gt_instances.bboxes.tolist()
    assert key_box == [[(64 - 25) / 2, 8 / 2, (64 - 9) / 2, 28 / 2]]
    assert frames[0].gt_instances.instances_ids.tolist() == [1]


def test_broadcaster_shares_the_flip_between_frames(tmp_path):
    dataset = DATASETS.build(dict(type='CocoVIDDataset', ann_file=write_tiny_video(tmp_path),
                                  data_prefix=dict(img_path=str(tmp_path)),
                                  pipeline=train_pipeline(flip_prob=0.5)))
    random.seed(1)
    np.random.seed(1)
    outcomes = set()
    for _ in range(12):
        flips = [s.flip for s in dataset[3]['data_samples'].video_data_samples]
        assert len(set(flips)) == 1
        outcomes.add(flips[0])
    assert outcomes == {True, False}


def test_default_sampler_visits_every_key_frame_once(tmp_path):
    dataset = DATASETS.build(dict(type='CocoVIDDataset', ann_file=write_tiny_video(tmp_path),
                                  data_prefix=dict(img_path=str(tmp_path)),
                                  pipeline=[dict(type='PastRefFrameSample', num_ref_frames=2,
                                                 frame_range=2)]))
    sampler = DefaultSampler(dataset, shuffle=True, seed=0)
    key_frames = sorted(dataset[i]['frame_id'][0] for i in sampler)
    assert key_frames == [0, 1, 2, 3, 4, 5]
