"""Frames drawn for people: small frames are upscaled and every text fits inside the image;
the dataset browser (GT, instance colours, degraded flag) and the demo's detection drawing."""
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from mmdet.structures import DetDataSample
from mmengine.structures import InstanceData

from ssga_mmdet.toy_vid import make_toy_vid
from ssga_mmdet.visualization import (draw_frame, font_for, instance_colour, upscale,
                                      wrap_status)

sys.path.insert(0, str(Path(__file__).parent))
from tool_loading import load_tool  # noqa: E402

LONG_STATUS = ('toyvid_val_0000 | frame 17 (18/20) | 12 objects | degraded: motion_blur | '
               'stages used 3 | 4.2 FPS (cuda:0)')


def inside(rect, image) -> bool:
    x, y, w, h = rect
    return x >= 0 and y >= 0 and x + w <= image.shape[1] and y + h <= image.shape[0]


def test_a_128px_frame_is_upscaled_and_its_text_fits():
    frame = np.random.default_rng(0).integers(0, 255, (128, 128, 3), np.uint8)
    boxes = [(0, 0, 30, 30), (100, 50, 128, 90), (40, 60, 70, 80)]  # top edge, right edge
    texts = ['square_checks 0.97', 'disc_stripes 0.55', 'disc_dots 0.31']
    colours = [instance_colour(i) for i in range(3)]
    drawn, rects = draw_frame(frame, boxes, texts, colours, LONG_STATUS)
    assert drawn.shape == (512, 512, 3)
    assert len(rects) > len(texts)  # the status did not fit one line at 512 px: wrapped
    scale, thickness = font_for(drawn)
    for rect, text in zip(rects, texts):
        assert inside(rect, drawn), (text, rect)
        (w, h), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)
        assert rect[2] >= w and h >= 10  # the whole label, at a readable height
    status_lines, status_scale = wrap_status(LONG_STATUS, 512 - 2 * 3, scale, thickness)
    assert ' | '.join(status_lines) == LONG_STATUS
    for rect, line in zip(rects[len(texts):], status_lines):
        assert inside(rect, drawn), (line, rect)
        (w, _), _ = cv2.getTextSize(line, cv2.FONT_HERSHEY_SIMPLEX, status_scale, thickness)
        assert rect[2] == w and w <= 512
    x, y, w, h = rects[len(texts)]
    assert (drawn[y:y + h, x:x + w].min(axis=-1) > 200).any()  # white text was drawn
    assert (frame == np.random.default_rng(0).integers(0, 255, (128, 128, 3), np.uint8)).all()


def test_large_frames_are_not_resized_and_colours_are_stable():
    frame = np.zeros((600, 800, 3), np.uint8)
    drawn, scale = upscale(frame)
    assert drawn.shape == frame.shape and scale == 1.0
    assert instance_colour(7) == instance_colour(7)
    assert len({instance_colour(i) for i in range(20)}) == 20


def write_video_json(root: Path, degraded=(False, True)) -> Path:
    """Two 64x64 frames, one instance moving right, the second frame flagged degraded."""
    images, annotations = [], []
    for f, flag in enumerate(degraded):
        name = f'v/{f:06d}.png'
        (root / 'v').mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / name), np.full((64, 64, 3), 90, np.uint8))
        images.append(dict(id=f + 1, video_id=1, frame_id=f, file_name=name, height=64,
                           width=64, degraded=flag, degradation='defocus' if flag else 'none'))
        annotations.append(dict(id=f + 1, image_id=f + 1, video_id=1, category_id=1,
                                instance_id=41, bbox=[10 + 10 * f, 30, 16, 16], area=256))
    path = root / 'ann.json'
    path.write_text(json.dumps(dict(categories=[dict(id=1, name='car')],
                                    videos=[dict(id=1, name='train/v')], images=images,
                                    annotations=annotations)))
    return path


def test_browser_keeps_an_instance_colour_and_flags_degraded_frames(tmp_path):
    tool = load_tool('tools/misc/browse_vid_dataset.py')
    ann = write_video_json(tmp_path / 'data')
    pngs = tool.browse(str(ann), str(tmp_path / 'data'), 0, str(tmp_path / 'out'))
    assert [Path(p).name for p in pngs] == ['000000.png', '000001.png']
    colour = np.array(instance_colour(41))
    for f, png in enumerate(pngs):
        image = cv2.imread(png)
        assert image.shape == (512, 512, 3)  # 64 px upscaled x8
        left, middle = (10 + 10 * f) * 8, (30 + 8) * 8  # the box's left edge, half-way down
        assert (image[middle, left] == colour).all()
    red = np.array((0, 0, 220))
    assert not (cv2.imread(pngs[0])[-1, 0] == red).all()
    assert (cv2.imread(pngs[1])[-1, 0] == red).all()  # the degraded frame is framed in red
    assert tool.frame_status('v', json.loads(ann.read_text())['images'][1], 1, 2, 1).endswith(
        'degraded: defocus')
    capture = cv2.VideoCapture(str(tmp_path / 'out' / 'v.mp4'))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 2


def test_browser_on_a_toyvid_config_and_its_errors(tmp_path):
    make_toy_vid(str(tmp_path / 'toy'), num_videos=(1, 1), num_frames=3, size=128)
    tool = load_tool('tools/misc/browse_vid_dataset.py')
    config = 'configs/ssga/ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py'
    repo = Path(__file__).resolve().parents[1]
    tool.main([str(repo / config), '--out', str(tmp_path / 'out'), '--cfg-options',
               f'val_dataloader.dataset.data_root={tmp_path / "toy"}/'])
    pngs = sorted((tmp_path / 'out' / 'toyvid_val_0000').glob('*.png'))
    assert len(pngs) == 3 and cv2.imread(str(pngs[0])).shape == (512, 512, 3)
    assert (tmp_path / 'out' / 'toyvid_val_0000.mp4').is_file()

    ann = tmp_path / 'toy' / 'annotations' / 'toy_vid_val.json'
    with pytest.raises(IndexError, match=r'--video 3 .*1 videos, valid indices 0\.\.0'):
        tool.browse(str(ann), str(tmp_path / 'toy' / 'Data' / 'VID'), 3, str(tmp_path / 'x'))
    with pytest.raises(FileNotFoundError, match='000000.JPEG'):
        tool.browse(str(ann), str(tmp_path / 'nowhere'), 0, str(tmp_path / 'x'))
    with pytest.raises(FileNotFoundError, match='missing.json'):
        tool.browse(str(tmp_path / 'missing.json'), str(tmp_path), 0, str(tmp_path / 'x'))
    with pytest.raises(SystemExit, match='--img-root'):
        tool.main([str(ann)])


def test_demo_draws_labelled_detections_above_the_threshold():
    demo = load_tool('tools/demo_video.py')
    result = DetDataSample(metainfo=dict(stages_used=2))
    result.pred_instances = InstanceData(
        bboxes=torch.tensor([[10., 10., 60., 60.], [70., 70., 120., 120.]]),
        scores=torch.tensor([0.9, 0.1]), labels=torch.tensor([1, 0]))
    meta = dict(classes=('disc_stripes', 'disc_dots'), palette=[(220, 20, 60), (0, 128, 255)])
    frame = np.full((128, 128, 3), 128, np.uint8)
    drawn = demo.draw_detections(frame, result, meta, 0.5, 'frame 1 | stages used 2')
    none = demo.draw_detections(frame, result, meta, 0.95, 'frame 1 | stages used 2')
    assert drawn.shape == (512, 512, 3)
    colour = np.array((255, 128, 0))  # disc_dots' palette entry, BGR
    assert (drawn[35 * 4, 10 * 4] == colour).all() and not (none[35 * 4, 10 * 4] == colour).all()
    assert (drawn[95 * 4, 70 * 4] == none[95 * 4, 70 * 4]).all()  # score 0.1: not drawn

    class OldAPI:
        stages_used = 3
    assert demo.stages_of(result, OldAPI()) == 2
    assert demo.stages_of(DetDataSample(), OldAPI()) == 3
