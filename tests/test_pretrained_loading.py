"""Issue 8: a plain mmdet checkpoint of the base detector loads into SSGAVideoDetector (key
prefix mapped, changed class counts reported by name, backbone/neck required), SSGA's own
checkpoints and --resume still load, the COCO -> VID class converter, and the step-1
configs of the two-step recipe (plain mmdet, same detector as the SSGA configs)."""
import copy
import itertools
import json
import logging
import os.path as osp
import re
import sys
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from mmdet.registry import DATASETS, MODELS
from mmengine.config import Config, ConfigDict
from mmengine.logging import MMLogger
from mmengine.runner import load_checkpoint, save_checkpoint
from mmengine.runner.checkpoint import _load_checkpoint

from ssga_mmdet.datasets import IMAGENET_VID_CLASSES
from ssga_mmdet.toy_vid import make_toy_vid
from ssga_mmdet.models.video.checkpoint_mapping import (CheckpointMismatchError, group_keys,
                                                  prepare_wrapper_state_dict)

sys.path.insert(0, str(Path(__file__).parent))
from tiny_models import tiny_detector_cfg  # noqa: E402
from tool_loading import load_tool  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
BASE_CFG = 'configs/toy/faster-rcnn_r18-tiny_fpn_1xb8-4e_toyvid.py'
SSGA_CFG = 'configs/ssga/ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py'
VID = tuple(name for _, name in IMAGENET_VID_CLASSES)
_names = itertools.count()




train_tool = load_tool('tools/train.py')
converter = load_tool('tools/model_converters/coco_to_vid_classes.py')
train_frames_only = load_tool('tools/dataset_converters/imagenet_vid_to_coco.py').train_frames_only


@contextmanager
def captured_log(logger=None):
    """The messages mmengine's current logger (or ``logger``) writes inside the block."""
    logger = logger or MMLogger.get_instance(f'test_pretrained_{next(_names)}')
    messages = []
    handler = logging.Handler(logging.DEBUG)
    handler.emit = lambda record: messages.append(record.getMessage())
    logger.addHandler(handler)
    try:
        yield messages
    finally:
        logger.removeHandler(handler)


def state_dict_of(path) -> dict:
    checkpoint = _load_checkpoint(str(path), map_location='cpu')
    return checkpoint.get('state_dict', checkpoint)


# ------------------------------------------------------- through mmdet's Runner
def runner_cfg(config, root, work_dir, **options):
    """tools/train.py's config: data at ``root`` loaded in-process, no validation."""
    opts = {f'{split}_dataloader.{key}': value for split in ('train', 'val', 'test')
            for key, value in (('dataset.data_root', f'{root}/'), ('num_workers', 0),
                               ('persistent_workers', False))}
    opts.update(val_cfg=None, val_dataloader=None, val_evaluator=None,
                experiment_name=f'{Path(work_dir).name}_{next(_names)}', **options)
    return train_tool.load_config(str(REPO / config), opts, 'none', str(work_dir))


@pytest.fixture(scope='module')
def toy(tmp_path_factory):
    root = tmp_path_factory.mktemp('toy_vid')
    make_toy_vid(str(root), num_videos=(2, 1), num_frames=6, size=128)
    return root


@pytest.fixture(scope='module')
def base_ckpt(toy, tmp_path_factory):
    """The plain mmdet base detector, trained one epoch (2 iterations) and saved by the
    Runner, through tools/train.py's own config and runner set-up."""
    work = tmp_path_factory.mktemp('base')
    cfg = runner_cfg(BASE_CFG, toy, work, **{'train_cfg.max_epochs': 1,
                                            'train_cfg.val_interval': 1})
    train_tool.build_runner(cfg).train()
    assert (work / 'epoch_1.pth').is_file()
    return work / 'epoch_1.pth'


def test_runner_checkpoint_of_the_plain_base_loads_whole_into_the_wrapper(toy, base_ckpt,
                                                                        tmp_path):
    cfg = runner_cfg(SSGA_CFG, toy, tmp_path, load_from=str(base_ckpt))
    runner = train_tool.build_runner(cfg)
    with captured_log(runner.logger) as log:
        runner.load_or_resume()
    saved = state_dict_of(base_ckpt)
    loaded = runner.model.detector.state_dict()
    assert set(saved) == set(loaded)  # backbone, neck, RPN and R-CNN heads, BN buffers
    for key, value in saved.items():
        assert torch.equal(loaded[key], value), key
    text = '\n'.join(log)
    assert 'a plain FasterRCNN checkpoint: its 150 keys are mapped under detector.' in text
    head_tensors = len(runner.model.ssga_head.state_dict())
    assert (f'trained from scratch (not in the FasterRCNN checkpoint, {head_tensors} '
            f'tensors): ssga_head.*') in text
    assert 'shape differs' not in text and 'not used' not in text


def test_ssga_trains_from_the_base_and_resumes_through_tools_train(toy, base_ckpt, tmp_path):
    iters = lambda n: {'train_cfg.max_iters': n, 'train_cfg.val_interval': n,  # noqa: E731
                       'default_hooks.checkpoint.interval': 1}
    train_tool.build_runner(runner_cfg(SSGA_CFG, toy, tmp_path, load_from=str(base_ckpt),
                                       **iters(1))).train()
    first = state_dict_of(tmp_path / 'iter_1.pth')
    for key, value in state_dict_of(base_ckpt).items():  # the base is frozen whole
        assert torch.equal(first[f'detector.{key}'], value), key

    cfg = runner_cfg(SSGA_CFG, toy, tmp_path, **iters(2))
    cfg.resume, cfg.load_from = True, None  # what tools/train.py --resume sets
    runner = train_tool.build_runner(cfg)
    with captured_log(runner.logger) as log:
        runner.train()
    loaded = [m for m in log if 'tensors load from the checkpoint' in m]
    assert len(loaded) == 1
    counts = re.search(r"(\d+) of the model's (\d+) tensors", loaded[0]).groups()
    assert counts[0] == counts[1]  # every tensor resumes, the head's included
    assert any('resumed' in m and 'iter: 1' in m for m in log)
    assert (tmp_path / 'iter_2.pth').is_file()


def test_a_changed_class_count_is_reported_by_name_and_left_to_training(base_ckpt):
    cfg = Config.fromfile(str(REPO / SSGA_CFG))
    cfg.model.detector.roi_head = dict(bbox_head=dict(num_classes=3))  # the base has 4
    torch.manual_seed(0)
    model = MODELS.build(cfg.model)
    before = copy.deepcopy(model.detector.roi_head.bbox_head.state_dict())
    with captured_log() as log:
        load_checkpoint(model, str(base_ckpt), map_location='cpu')
    assert ('trained from scratch (shape differs from the FasterRCNN checkpoint): '
            'detector.roi_head.bbox_head.fc_cls.weight (4 -> 3 classes + background), '
            'detector.roi_head.bbox_head.fc_cls.bias (4 -> 3 classes + background), '
            'detector.roi_head.bbox_head.fc_reg.weight (4 -> 3 classes, 4 box deltas each), '
            'detector.roi_head.bbox_head.fc_reg.bias (4 -> 3 classes, 4 box deltas each)'
            ) in log
    # this config freezes the whole base (unfrozen_detector_modules=[]): they would stay random
    assert any(m.startswith('frozen at their initialisation, so never trained (4 of those') and
               'detector.roi_head.bbox_head.fc_cls.*, detector.roi_head.bbox_head.fc_reg.*' in m
               for m in log)
    saved = state_dict_of(base_ckpt)
    for key, value in model.detector.state_dict().items():
        if '.fc_cls.' in key or '.fc_reg.' in key:
            assert torch.equal(value, before[key.split('bbox_head.', 1)[1]]), key  # init kept
        else:
            assert torch.equal(value, saved[key]), key


# --------------------------------------------------- tiny mmdet models, no data
def tiny_wrapper(name='faster_rcnn', num_classes=3):
    strides = [4, 8, 16, 32] if name == 'faster_rcnn' else [8, 16, 32, 64]
    head = dict(num_stages=2, glimpse_scales=(1.5, 1.0), roi_extractor=dict(
        type='SingleRoIExtractor', out_channels=256, featmap_strides=strides,
        roi_layer=dict(type='RoIAlign', output_size=7, sampling_ratio=2)))
    torch.manual_seed(0)
    return MODELS.build(dict(type='SSGAVideoDetector', ssga_head=head,
                             detector=tiny_detector_cfg(name, num_classes)))


def tiny_detector(name, num_classes=3, seed=1):
    torch.manual_seed(seed)
    detector = MODELS.build(ConfigDict(tiny_detector_cfg(name, num_classes)))
    detector.init_weights()
    with torch.no_grad():  # distinct rows everywhere, biases included
        for p in detector.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    return detector


def test_a_deformable_detr_checkpoint_loads_its_direct_parameters_and_reports_classes(
        tmp_path):
    base = tiny_detector('deformable_detr', num_classes=3)
    save_checkpoint(base.state_dict(), str(tmp_path / 'base.pth'))
    model = tiny_wrapper('deformable_detr', num_classes=3)
    load_checkpoint(model, str(tmp_path / 'base.pth'), map_location='cpu')
    loaded = model.detector.state_dict()
    for key, value in base.state_dict().items():  # level_embed too: not in a submodule
        assert torch.equal(loaded[key], value), key

    other = tiny_wrapper('deformable_detr', num_classes=5)
    with captured_log() as log:
        load_checkpoint(other, str(tmp_path / 'base.pth'), map_location='cpu')
    assert ('trained from scratch (shape differs from the DeformableDETR checkpoint): '
            'detector.bbox_head.cls_branches.*.weight (3 -> 5 classes), '
            'detector.bbox_head.cls_branches.*.bias (3 -> 5 classes)') in log


def test_an_unrelated_checkpoint_is_refused_naming_what_is_missing(tmp_path):
    unrelated = torch.nn.Sequential(torch.nn.Linear(3, 3))
    save_checkpoint(unrelated.state_dict(), str(tmp_path / 'unrelated.pth'))
    with pytest.raises(CheckpointMismatchError) as error:
        load_checkpoint(tiny_wrapper(), str(tmp_path / 'unrelated.pth'))
    message = str(error.value)
    assert 'cannot initialise the wrapped FasterRCNN' in message
    assert 'backbone/neck weights would not load' in message
    assert 'missing from the checkpoint' in message and 'detector.backbone.*' in message
    assert 'detector.neck.*' in message and 'the checkpoint holds 2 tensors, e.g. 0.weight' \
        in message
    assert isinstance(error.value, KeyError)  # what a missing key is

    # a detector whose neck differs (same keys, other widths): its neck would not load
    cfg = tiny_detector_cfg('faster_rcnn')
    cfg['neck']['out_channels'] = 64
    save_checkpoint(MODELS.build(ConfigDict(cfg)).state_dict(), str(tmp_path / 'narrow.pth'))
    with pytest.raises(CheckpointMismatchError, match=r'shape differs \(\d+\): '
                       r'detector\.neck\.lateral_convs\.0\.conv\.weight \(checkpoint '
                       r'\(64, 64, 1, 1\), model \(256, 64, 1, 1\)\)'):
        load_checkpoint(tiny_wrapper(), str(tmp_path / 'narrow.pth'))

    # a bare backbone checkpoint: told where it goes instead
    backbone = MODELS.build(ConfigDict(tiny_detector_cfg('faster_rcnn'))).backbone
    save_checkpoint(backbone.state_dict(), str(tmp_path / 'backbone.pth'))
    with pytest.raises(CheckpointMismatchError, match='bare backbone checkpoint'):
        load_checkpoint(tiny_wrapper(), str(tmp_path / 'backbone.pth'))


def test_group_keys_names_whole_modules_and_stars_indices():
    universe = ['a.0.w', 'a.1.w', 'b.0.w', 'b.1.w', 'c.w', 'c.b']
    assert group_keys(['a.0.w', 'a.1.w', 'c.w'], universe) == ['a.*', 'c.w']
    assert group_keys(['b.0.w', 'b.1.w']) == ['b.*.w']


# ------------------------------------------------------------------ converter
def fake_coco_checkpoint(path, name):
    detector = tiny_detector(name, num_classes=80)
    save_checkpoint(dict(meta=dict(dataset_meta=dict(classes=converter.COCO_CLASSES)),
                         state_dict=detector.state_dict()), str(path))
    return detector.state_dict()


COPIED = {'airplane': 'airplane', 'bear': 'bear', 'bicycle': 'bicycle', 'bird': 'bird',
          'bus': 'bus', 'car': 'car', 'cattle': 'cow', 'dog': 'dog', 'domestic_cat': 'cat',
          'elephant': 'elephant', 'horse': 'horse', 'motorcycle': 'motorcycle',
          'sheep': 'sheep', 'train': 'train', 'watercraft': 'boat', 'zebra': 'zebra'}


def test_converter_maps_a_softmax_rcnn_head_row_by_row(tmp_path, capsys):
    src = fake_coco_checkpoint(tmp_path / 'coco.pth', 'faster_rcnn')
    converter.main([str(tmp_path / 'coco.pth'), str(tmp_path / 'vid.pth')])
    printed = capsys.readouterr().out
    assert 'roi_head.bbox_head.fc_cls.weight: (81, 1024) -> (31, 1024), class scores, ' \
           'background row kept last' in printed
    assert '  27 watercraft    <-  8 boat\n' in printed
    assert 'trained from scratch (14 classes, initialised with the mean of the 80 COCO ' \
           'class rows): antelope, fox, giant_panda, hamster, lion, lizard, monkey, ' \
           'rabbit, red_panda, snake, squirrel, tiger, turtle, whale' in printed

    checkpoint = _load_checkpoint(str(tmp_path / 'vid.pth'), map_location='cpu')
    assert tuple(checkpoint['meta']['dataset_meta']['classes']) == VID
    out = checkpoint['state_dict']
    coco = converter.COCO_CLASSES
    for suffix in ('weight', 'bias'):
        cls, reg = (f'roi_head.bbox_head.fc_{k}.{suffix}' for k in ('cls', 'reg'))
        old_reg = src[reg].reshape(80, 4, *src[reg].shape[1:])
        new_reg = out[reg].reshape(30, 4, *src[reg].shape[1:])
        for i, name in enumerate(VID):
            if name in COPIED:
                j = coco.index(COPIED[name])
                assert torch.equal(out[cls][i], src[cls][j]), (name, suffix)
                assert torch.equal(new_reg[i], old_reg[j]), (name, suffix)
            else:
                torch.testing.assert_close(out[cls][i], src[cls][:80].mean(0))
                torch.testing.assert_close(new_reg[i], old_reg.mean(0))
        assert torch.equal(out[cls][30], src[cls][80])  # background stays last
    changed = {k for k in src if '.fc_cls.' in k or '.fc_reg.' in k}
    assert len(changed) == 4
    for key in set(src) - changed:
        assert torch.equal(out[key], src[key]), key

    # the converted checkpoint fills a 30-class wrapper: nothing trained from scratch
    model = tiny_wrapper('faster_rcnn', num_classes=30)
    report = prepare_wrapper_state_dict(model, dict(out))
    assert not report.reshaped and all(k.startswith('ssga_head.') for k in report.missing)


def test_converter_maps_sigmoid_detr_branches_with_the_prior_init(tmp_path):
    src = fake_coco_checkpoint(tmp_path / 'coco.pth', 'deformable_detr')
    report = converter.convert_checkpoint(str(tmp_path / 'coco.pth'), str(tmp_path / 'vid.pth'),
                                          mapping={'giant_panda': 'bear'}, init='prior')
    assert report['copied']['giant_panda'] == 'bear' and len(report['copied']) == 17
    out = state_dict_of(tmp_path / 'vid.pth')
    branches = [k for k in src if '.cls_branches.' in k]
    assert branches and set(report['tensors']) == set(branches)
    coco = converter.COCO_CLASSES
    for key in branches:
        assert out[key].shape[0] == 30
        for i, name in enumerate(VID):
            source = dict(COPIED, giant_panda='bear').get(name)
            if source is not None:
                assert torch.equal(out[key][i], src[key][coco.index(source)])
            elif key.endswith('.bias'):
                assert out[key][i].item() == pytest.approx(np.log(0.01 / 0.99))
            else:
                assert not out[key][i].any()
    model = tiny_wrapper('deformable_detr', num_classes=30)
    report = prepare_wrapper_state_dict(model, dict(out))
    assert not report.reshaped


def test_converter_refuses_checkpoints_that_are_not_coco(tmp_path):
    detector = tiny_detector('faster_rcnn', num_classes=30)
    save_checkpoint(dict(meta=dict(dataset_meta=dict(classes=VID)),
                         state_dict=detector.state_dict()), str(tmp_path / 'vid.pth'))
    with pytest.raises(ValueError, match='not the 80 COCO classes.*already converted'):
        converter.convert_checkpoint(str(tmp_path / 'vid.pth'), str(tmp_path / 'out.pth'))
    with pytest.raises(SystemExit, match='^error: .*already converted'):  # the CLI: no trace
        converter.main([str(tmp_path / 'vid.pth'), str(tmp_path / 'out.pth')])
    save_checkpoint(detector.state_dict(), str(tmp_path / 'bare.pth'))  # no meta
    with pytest.raises(ValueError, match='31 rows, expected 80 or 81'):
        converter.convert_checkpoint(str(tmp_path / 'bare.pth'), str(tmp_path / 'out.pth'))


# ------------------------------------------------------------- step-1 configs
PAIRS = {'deformable-detr_r50_8xb2-7e_imagenetvid-det.py':
         'ssga_deformable-detr_r50_8xb1-7e_imagenetvid.py',
         'conditional-detr_r50_8xb2-7e_imagenetvid-det.py':
         'ssga_conditional-detr_r50_8xb1-7e_imagenetvid.py',
         'dab-detr_r50_8xb2-7e_imagenetvid-det.py': 'ssga_dab-detr_r50_8xb1-7e_imagenetvid.py',
         'dino-4scale_r50_8xb2-7e_imagenetvid-det.py':
         'ssga_dino-4scale_r50_8xb1-7e_imagenetvid.py',
         'faster-rcnn_r50_fpn_8xb2-7e_imagenetvid-det.py':
         'ssga_faster-rcnn_r50_fpn_8xb1-7e_imagenetvid.py'}


def test_every_step1_config_is_paired_with_an_ssga_config():
    shipped = {osp.basename(p) for p in (REPO / 'configs/vid_base').glob('*.py')}
    assert shipped == set(PAIRS)


@pytest.mark.parametrize('base_cfg', sorted(PAIRS))
def test_a_step1_checkpoint_fills_the_detector_of_its_ssga_config(base_cfg):
    base = Config.fromfile(str(REPO / 'configs/vid_base' / base_cfg))
    assert base.model.type != 'SSGAVideoDetector'  # plain mmdet
    base_state = MODELS.build(base.model).state_dict()
    ssga = MODELS.build(Config.fromfile(str(REPO / 'configs/ssga' / PAIRS[base_cfg])).model)
    report = prepare_wrapper_state_dict(ssga, dict(base_state))
    assert not report.reshaped and not report.unexpected
    assert report.missing and all(k.startswith('ssga_head.') for k in report.missing)


def write_coco(path, root, folder, num_images, video):
    """A COCO(-VID) json with one box an image; VID frames 0, 2, 4.. are training frames."""
    images, annotations = [], []
    (root / 'Data' / folder / 'train').mkdir(parents=True, exist_ok=True)
    for i in range(num_images):
        file_name = f'train/{folder}{i}.JPEG'
        cv2.imwrite(str(root / 'Data' / folder / file_name),
                    np.full((40, 60, 3), 9 * i, np.uint8))
        images.append(dict(id=i + 1, file_name=file_name, height=40, width=60,
                           **(dict(video_id=1, frame_id=i, is_vid_train_frame=i % 2 == 0)
                              if video else {})))
        annotations.append(dict(id=i + 1, image_id=i + 1, category_id=i % 30 + 1,
                                bbox=[5, 5, 20, 15], area=300, iscrowd=0))
    categories = [dict(id=k + 1, name=n) for k, n in enumerate(VID)]
    path.write_text(json.dumps(dict(categories=categories, images=images,
                                    annotations=annotations, videos=[dict(id=1, name='v')])))


def write_train_frames_json(src, dst):
    """The VID json cut to its training frames, as the ImageNet VID converter writes it."""
    Path(dst).write_text(json.dumps(train_frames_only(json.loads(Path(src).read_text()))))


def test_step1_data_settings_read_vid_training_frames_and_det_images(tmp_path):
    ann = tmp_path / 'annotations'
    ann.mkdir()
    write_coco(ann / 'imagenet_vid_train.json', tmp_path, 'VID', 5, True)
    write_train_frames_json(ann / 'imagenet_vid_train.json',
                            ann / 'imagenet_vid_train_15frames.json')
    write_coco(ann / 'imagenet_det_30cls.json', tmp_path, 'DET', 2, False)
    write_coco(ann / 'imagenet_vid_val.json', tmp_path, 'VID', 3, True)
    cfg = Config.fromfile(
        str(REPO / 'configs/vid_base/faster-rcnn_r50_fpn_8xb2-7e_imagenetvid-det.py'))
    train = cfg.train_dataloader.dataset
    for part in train.datasets:
        part.data_root = f'{tmp_path}/'
    dataset = DATASETS.build(train)
    assert len(dataset) == 3 + 2 and tuple(dataset.metainfo['classes']) == VID
    assert [dataset[i]['data_samples'].img_path.rsplit('/', 1)[1] for i in range(3)] == [
        'VID0.JPEG', 'VID2.JPEG', 'VID4.JPEG']
    sample = dataset[4]  # a DET image, a plain detection sample
    assert sample['inputs'].shape[-2:] == (600, 900)  # short side 600 (40x60 -> 600x900)
    assert sample['data_samples'].gt_instances.labels.tolist() == [1]
    val = cfg.val_dataloader.dataset
    val.data_root = f'{tmp_path}/'
    assert len(DATASETS.build(val)) == 3  # every frame of the val videos
    assert cfg.val_evaluator.type == 'VIDMetric'
