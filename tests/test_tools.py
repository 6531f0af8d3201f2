"""The command-line tools end to end on the shipped ToyVID configs, on a ToyVID made tiny
(2 train videos, 1 val video, 6 frames): train (plain mmdet base, then SSGA on it, resume),
test (--out pkl/json, --show-dir, leaderboard files), benchmark, get_flops, demo_video."""
import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from ssga_mmdet.toy_vid import make_toy_vid

sys.path.insert(0, str(Path(__file__).parent))
from tool_loading import load_tool  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
BASE_CFG = 'configs/toy/faster-rcnn_r18-tiny_fpn_1xb8-4e_toyvid.py'
SSGA_CFG = 'configs/ssga/ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py'
NUM_VAL_FRAMES = 6


def data_options(root: Path) -> list:
    """--cfg-options pointing every dataloader and evaluator at ``root``, in-process
    loading (no worker processes on a 2-core CI)."""
    opts = [f'{split}_dataloader.{key}' for split in ('train', 'val', 'test')
            for key in (f'dataset.data_root={root}/', 'num_workers=0',
                        'persistent_workers=False')]
    ann = root / 'annotations' / 'toy_vid_val.json'
    return opts + [f'val_evaluator.ann_file={ann}', f'test_evaluator.ann_file={ann}']


def run(*args, check=True):
    env = dict(os.environ, OMP_NUM_THREADS='1', PYTHONWARNINGS='ignore')
    proc = subprocess.run([sys.executable, *map(str, args)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=600)
    output = proc.stdout + proc.stderr
    if check:
        assert proc.returncode == 0, output[-4000:]
    return proc.returncode, output




@pytest.fixture(scope='module')
def toy(tmp_path_factory):
    root = tmp_path_factory.mktemp('toy_vid')
    make_toy_vid(str(root), num_videos=(2, 1), num_frames=NUM_VAL_FRAMES, size=128)
    return root


def SSGA_ITERS(n):
    """--cfg-options for n iterations of the (iteration-based) SSGA config, validated and
    saved at the end."""
    return (f'train_cfg.max_iters={n}', f'train_cfg.val_interval={n}',
            f'default_hooks.checkpoint.interval={n}')


@pytest.fixture(scope='module')
def work(tmp_path_factory):
    return tmp_path_factory.mktemp('work_dirs')


@pytest.fixture(scope='module')
def base_ckpt(toy, work):
    """tools/train.py on the plain mmdet base config (one epoch)."""
    _, out = run('tools/train.py', BASE_CFG, '--work-dir', work / 'base', '--cfg-options',
                 *data_options(toy), 'train_cfg.max_epochs=1')
    assert 'Epoch(train) [1]' in out
    ckpt = work / 'base' / 'epoch_1.pth'
    assert ckpt.is_file()
    return ckpt


@pytest.fixture(scope='module')
def ssga_ckpt(toy, work, base_ckpt):
    """tools/train.py on the SSGA config (iteration-based), from the base checkpoint."""
    _, out = run('tools/train.py', SSGA_CFG, '--work-dir', work / 'ssga', '--cfg-options',
                 *data_options(toy), *SSGA_ITERS(4), f'load_from={base_ckpt}')
    assert 's4.loss_cls' in out  # every stage is trained
    assert (work / 'ssga' / 'stages_used_val.json').is_file()  # DynamicStopHook after val
    ckpt = work / 'ssga' / 'iter_4.pth'
    assert ckpt.is_file()
    return ckpt


def test_train_resumes_from_the_latest_checkpoint(toy, work, ssga_ckpt):
    shutil.copytree(work / 'ssga', work / 'resume')  # the config keeps one checkpoint
    _, out = run('tools/train.py', SSGA_CFG, '--work-dir', work / 'resume', '--resume',
                 '--cfg-options', *data_options(toy), *SSGA_ITERS(8),
                 'train_cfg.val_interval=100')
    assert 'iter: 4' in out and 'resumed' in out
    assert (work / 'resume' / 'iter_8.pth').is_file()


def newest_run(work_dir: Path) -> str:
    """Timestamp of the newest run (its log folder) in ``work_dir``."""
    return sorted(p.name for p in work_dir.iterdir() if p.is_dir() and p.name[:8].isdigit())[-1]


def test_test_writes_metrics_leaderboard_raw_results_and_drawn_frames(toy, work, ssga_ckpt):
    wd = work / 'ssga_test'
    _, out = run('tools/test.py', SSGA_CFG, ssga_ckpt, '--work-dir', wd, '--out',
                 wd / 'results.pkl', '--show-dir', 'vis', '--cfg-options', *data_options(toy))
    stamp = newest_run(wd)
    metrics = json.loads((wd / stamp / f'{stamp}.json').read_text())
    assert 'vid/bbox_mAP' in metrics and 'vid/vid_AP50' in metrics
    board = json.loads((wd / f'{stamp}.leaderboard.json').read_text())
    assert board['num_images'] == NUM_VAL_FRAMES
    assert 'COCO mAP' in (wd / f'{stamp}.leaderboard.md').read_text()
    assert (wd / f'{stamp}.bbox.json').is_file()

    with open(wd / 'results.pkl', 'rb') as f:
        frames = pickle.load(f)
    assert [(r['video_id'], r['frame_id']) for r in frames] == [
        (1, t) for t in range(NUM_VAL_FRAMES)]
    for frame in frames:
        assert set(frame['pred_instances']) == {'bboxes', 'scores', 'labels'}
        assert frame['pred_instances']['bboxes'].shape[-1] == 4
        assert 'gt_instances' not in frame and 'instances' not in frame

    drawn = sorted((wd / stamp / 'vis').rglob('*.JPEG'))
    assert len(drawn) == NUM_VAL_FRAMES and drawn[0].parent.name == 'toyvid_val_0000'
    assert cv2.imread(str(drawn[0])) is not None


def test_test_time_settings_take_effect_from_the_head_test_cfg_only(toy, work, ssga_ckpt):
    """One home: model.ssga_head.test_cfg reaches tools/test.py; the hook refuses them."""
    for options, expected in ((['model.ssga_head.test_cfg.delta=-1.0'], [1]),
                              (['model.ssga_head.test_cfg.delta=1.0',
                                'model.ssga_head.test_cfg.max_stages=2'], [2])):
        wd = work / f'settings_{expected[0]}'
        run('tools/test.py', SSGA_CFG, ssga_ckpt, '--work-dir', wd, '--cfg-options',
            *data_options(toy), *options)
        used = json.loads((wd / 'stages_used_test.json').read_text())
        assert sorted(set(used['per_frame'])) == expected, options
    code, out = run('tools/test.py', SSGA_CFG, ssga_ckpt, '--work-dir', work / 'refused',
                    '--cfg-options', *data_options(toy), 'custom_hooks.0.delta=0.8',
                    check=False)
    assert code != 0 and 'model.ssga_head.test_cfg.delta' in out


def test_test_on_the_plain_mmdet_base_config_writes_raw_json_and_frames(toy, work, base_ckpt):
    wd = work / 'base_test'
    run('tools/test.py', BASE_CFG, base_ckpt, '--work-dir', wd, '--out', wd / 'raw.json',
        '--show-dir', 'vis', '--cfg-options', *data_options(toy))
    raw = json.loads((wd / 'raw.json').read_text())
    stamp = newest_run(wd)
    assert raw == json.loads((wd / f'{stamp}.bbox.json').read_text())
    assert raw and set(raw[0]) == {'image_id', 'category_id', 'bbox', 'score'}
    assert (wd / f'{stamp}.leaderboard.md').is_file()
    drawn = sorted((wd / stamp / 'vis').rglob('*.JPEG'))  # one folder per video: no clashes
    assert len(drawn) == NUM_VAL_FRAMES and drawn[0].parent.name == 'toyvid_val_0000'


def test_benchmark_prints_fps_of_both_models_with_the_device(toy, work, ssga_ckpt):
    plot = work / 'fps.png'
    _, out = run('tools/analysis_tools/benchmark.py', SSGA_CFG, ssga_ckpt, '--num-frames', 4,
                 '--warmup', 2, '--deltas', 1.0, -1.0, '--plot', plot, '--cfg-options',
                 *data_options(toy))
    device = next(line for line in out.splitlines() if line.startswith('device: '))[8:]
    assert 'CPU' in device
    lines = out.splitlines()
    base = [line for line in lines if line.startswith('base FasterRCNN: ')]
    assert len(base) == 1 and 'FPS' in base[0] and base[0].endswith(f'on {device}')
    every = next(line for line in lines if line.startswith('SSGA delta=1: '))
    assert 'mean stages 4.00 of 4' in every and 'SSGA/base' in every
    assert 'mean stages 1.00 of 4' in next(line for line in lines
                                           if line.startswith('SSGA delta=-1: '))
    assert sum(line.startswith('| SSGA |') for line in lines) == 2
    assert cv2.imread(str(plot)) is not None


def test_get_flops_reports_the_base_and_each_stage(toy):
    _, out = run('tools/analysis_tools/get_flops.py', SSGA_CFG, '--shape', 128, 128)
    lines = out.splitlines()
    assert any(line.startswith('Base detector FasterRCNN: ') and 'GFLOPs' in line
               for line in lines)
    for stage in (1, 2, 3, 4):
        assert any(line.startswith(f'  stage {stage}: ') for line in lines)
    head = next(line for line in lines if line.startswith('  remember + all 4 stages: '))
    assert "of the base detector's FLOPs" in head
    # the toy config embeds each frame's boxes once, when it is remembered: counted there
    remember = next(line for line in lines if line.startswith('  remember (once per frame'))
    assert float(remember.split(': ')[-1].split()[0]) > 0
    assert any(line.startswith('Not counted') for line in lines)


def test_demo_video_writes_a_readable_mp4(toy, work, ssga_ckpt):
    frames = toy / 'Data' / 'VID' / 'val' / 'toyvid_val_0000'
    out_file = work / 'demo' / 'out.mp4'
    _, out = run('tools/demo_video.py', SSGA_CFG, ssga_ckpt, frames, '--out', out_file,
                 '--score-thr', 0.05)
    assert f'{NUM_VAL_FRAMES} frames' in out
    capture = cv2.VideoCapture(str(out_file))
    count = 0
    while True:
        ok, image = capture.read()
        if not ok:
            break
        assert image.shape == (512, 512, 3)  # 128 px frames drawn upscaled: labels readable
        count += 1
    assert count == NUM_VAL_FRAMES


def test_test_tool_errors_are_clear(tmp_path):
    tool = load_tool('tools/test.py')
    with pytest.raises(FileNotFoundError, match='checkpoint not found'):
        tool.main([SSGA_CFG, str(tmp_path / 'missing.pth')])
    with pytest.raises(SystemExit):
        tool.parse_args([SSGA_CFG, 'x.pth', '--out', 'results.txt'])
    train = load_tool('tools/train.py')
    with pytest.raises(FileNotFoundError, match='config file not found'):
        train.main([str(tmp_path / 'missing.py')])


def test_dist_train_runs_on_cpu_with_gloo(toy, work, base_ckpt):
    env = dict(os.environ, OMP_NUM_THREADS='1', PYTHON=sys.executable, PORT='29517')
    proc = subprocess.run(
        ['bash', 'tools/dist_train.sh', SSGA_CFG, '2', '--work-dir', str(work / 'dist'),
         '--cfg-options', *data_options(toy), *SSGA_ITERS(4),
         f'load_from={base_ckpt}',
         # TrackImgSampler needs a video per rank: validate on the 2 train videos
         'val_dataloader.dataset.ann_file=annotations/toy_vid_train.json',
         f'val_evaluator.ann_file={toy}/annotations/toy_vid_train.json'],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    assert "backend='gloo'" in (work / 'dist' / SSGA_CFG.split('/')[-1]).read_text()
    assert (work / 'dist' / 'iter_4.pth').is_file()
