"""Every shipped config parses, builds its model, and (pointed at a tiny fixture) its data."""
import glob
import json
import os.path as osp

import cv2
import numpy as np
import pytest
import torch
from mmdet.registry import DATASETS, MODELS
from mmengine.config import Config
from mmengine.runner import load_checkpoint, save_checkpoint

from ssga_mmdet.datasets.imagenet_vid_dataset import IMAGENET_VID_CLASSES

ROOT = osp.dirname(osp.dirname(osp.abspath(__file__)))
CONFIGS = sorted(c for c in glob.glob(osp.join(ROOT, 'configs', '**', '*.py'), recursive=True)
                 if '/_base_/' not in c)
IMAGENET = [c for c in CONFIGS if c.endswith('_imagenetvid.py')]


def test_the_shipped_configs_are_there():
    names = {osp.basename(c) for c in IMAGENET}
    for detector in ('deformable-detr', 'conditional-detr', 'dab-detr', 'dino-4scale',
                     'faster-rcnn', 'smca-detr'):
        assert any(n.startswith(f'ssga_{detector}_r50') for n in names), detector


@pytest.mark.parametrize('path', CONFIGS, ids=lambda p: osp.relpath(p, ROOT))
def test_config_builds_its_model(path):
    cfg = Config.fromfile(path)
    model = MODELS.build(cfg.model)
    if cfg.model.type == 'SSGAVideoDetector':
        assert model.ssga_head.num_stages == 4
        assert model.stage_order == cfg.train_dataloader.dataset.get(
            'pipeline', cfg.train_dataloader.dataset.get('datasets', [{}])[0].get(
                'pipeline'))[0]['order']


def write_vid_fixture(root, name, classes, num_videos=2, num_frames=3, det=False):
    """A COCO-VID json and its JPEGs under root/Data/{VID,DET}."""
    images, annotations = [], []
    for v in range(num_videos):
        for f in range(1 if det else num_frames):
            file_name = f'train/v{v}/{f:06d}.JPEG'
            path = osp.join(root, 'Data', 'DET' if det else 'VID', file_name)
            img = np.full((40, 60, 3), 40 * f, np.uint8)
            import os
            os.makedirs(osp.dirname(path), exist_ok=True)
            cv2.imwrite(path, img)
            image = dict(id=len(images) + 1, file_name=file_name, height=40, width=60,
                         is_vid_train_frame=True)
            if not det:
                image.update(video_id=v + 1, frame_id=f)
            images.append(image)
            annotations.append(dict(id=len(annotations) + 1, image_id=image['id'],
                                    category_id=1 + v, instance_id=v + 1,
                                    bbox=[5, 5, 20, 15], area=300, iscrowd=0))
    data = dict(categories=[dict(id=i + 1, name=n) for i, n in enumerate(classes)],
                videos=[] if det else [dict(id=v + 1, name=f'v{v}') for v in range(num_videos)],
                images=images, annotations=annotations)
    with open(osp.join(root, 'annotations', name), 'w') as f:
        json.dump(data, f)


@pytest.mark.parametrize('path', IMAGENET[:1], ids=osp.basename)
def test_imagenet_vid_data_settings_load_a_fixture(path, tmp_path):
    (tmp_path / 'annotations').mkdir()
    classes = [name for _, name in IMAGENET_VID_CLASSES]
    write_vid_fixture(str(tmp_path), 'imagenet_vid_train.json', classes)
    write_vid_fixture(str(tmp_path), 'imagenet_vid_val.json', classes)
    write_vid_fixture(str(tmp_path), 'imagenet_det_30cls.json', classes, det=True)
    cfg = Config.fromfile(path)
    train = cfg.train_dataloader.dataset
    for part in train.datasets:
        part.data_root = str(tmp_path)
    dataset = DATASETS.build(train)
    sample = dataset[len(dataset) - 1]  # a DET image: a one-frame video
    refs = train.datasets[0].pipeline[0].num_ref_frames
    assert sample['inputs'].shape[0] == 1 + refs  # key frame + references (copies of itself)
    assert sample['inputs'].shape[-2:] == (600, 900)  # short side 600 (40x60 -> 600x900)
    val = cfg.val_dataloader.dataset
    val.data_root = str(tmp_path)
    val_set = DATASETS.build(val)
    frame = val_set[(1, 2)]
    assert frame['data_samples'][0].frame_id == 2


def test_plain_mmdet_checkpoint_of_the_base_detector_loads_into_the_wrapper(tmp_path):
    cfg = Config.fromfile(osp.join(ROOT, 'configs/ssga/ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py'))
    base = MODELS.build(Config.fromfile(osp.join(
        ROOT, 'configs/toy/faster-rcnn_r18-tiny_fpn_1xb8-4e_toyvid.py')).model)
    base.init_weights()
    save_checkpoint(base.state_dict(), str(tmp_path / 'base.pth'))
    wrapper = MODELS.build(cfg.model)
    load_checkpoint(wrapper, str(tmp_path / 'base.pth'), map_location='cpu')
    loaded = wrapper.detector.state_dict()
    for key, value in base.state_dict().items():
        assert torch.equal(loaded[key], value), key

    # an SSGA checkpoint (its own keys) loads back too
    save_checkpoint(wrapper.state_dict(), str(tmp_path / 'ssga.pth'))
    again = MODELS.build(cfg.model)
    load_checkpoint(again, str(tmp_path / 'ssga.pth'), map_location='cpu')
    assert torch.equal(again.detector.backbone.conv1.weight, base.backbone.conv1.weight)

    unrelated = torch.nn.Sequential(torch.nn.Linear(3, 3))
    save_checkpoint(unrelated.state_dict(), str(tmp_path / 'unrelated.pth'))
    with pytest.raises(KeyError, match='backbone/neck weights'):
        load_checkpoint(MODELS.build(cfg.model), str(tmp_path / 'unrelated.pth'))


def test_toy_video_clips_share_one_colour_jitter():
    """The SSGA finetune sees the base detector's colour jitter, drawn once per clip: a
    reference frame whose colours differ from its key frame's would teach the stages a
    colour change no real video shows."""
    from mmcv.transforms import Compose
    cfg = Config.fromfile(osp.join(ROOT, 'configs/_base_/datasets/toy_vid.py'))
    broadcaster = dict(cfg.train_pipeline[1])
    loaders = ('LoadImageFromFile', 'LoadTrackAnnotations')
    broadcaster['transforms'] = [t for t in broadcaster['transforms'] if t['type'] not in loaders]
    assert any(t['type'] == 'PhotoMetricDistortion' for t in broadcaster['transforms'])
    clip = Compose([broadcaster])
    image = np.random.default_rng(0).integers(0, 256, (128, 128, 3), dtype=np.uint8)
    changed = 0
    for _ in range(5):
        out = clip(dict(img=[image.copy() for _ in range(5)], img_shape=[(128, 128)] * 5,
                        ori_shape=[(128, 128)] * 5,
                        gt_bboxes=[np.zeros((0, 4), np.float32)] * 5))
        for other in out['img'][1:]:
            np.testing.assert_array_equal(other, out['img'][0])
        changed += not np.array_equal(out['img'][0], image)
    assert changed  # the jitter ran
