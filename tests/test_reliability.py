"""Reliability: bad input gets an error naming the file or field (or, for training
annotations, a counted skip with a warning); checkpoints stay weights-only and a refused or
truncated one is named; a long stream keeps memory flat; distributed test equals one process;
training killed mid-way resumes bit for bit, with in-process loading and with workers.

Covered elsewhere, not repeated here:
- repeated / missing frame ids: tests/test_vid_datasets.py
  (test_repeated_frame_id_is_an_error_naming_file_video_and_frame,
  test_frame_gap_is_an_error_unless_allowed, test_video_image_without_frame_id_is_an_error);
- an XML missing a field: tests/test_vid_converters.py (test_malformed_xml_names_file_and_field,
  test_missing_size_and_broken_xml, test_listed_frame_without_xml_is_an_error);
- an unknown key in ``ssga_head`` (``glimpse_scale=2.0`` -> TypeError naming it):
  tests/test_ssga_model.py;
- distributed training against one process on the same global batch:
  tests/test_distributed_training.py.
"""
import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from mmengine.config import Config
from mmengine.dataset import pseudo_collate
from mmengine.registry import DefaultScope

from mmdet.datasets.samplers import TrackImgSampler
from mmdet.registry import DATASETS
from ssga_mmdet.compat.safe_checkpoint import CheckpointError, check_checkpoint
from ssga_mmdet.datasets import coco_vid_dataset
from ssga_mmdet.toy_vid import make_toy_vid

REPO = Path(__file__).resolve().parents[1]
SSGA_CFG = 'configs/ssga/ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py'
DATA_CFG = REPO / 'configs/_base_/datasets/toy_vid.py'
VAL_VIDEO = 'toyvid_val_0000'

sys.path.insert(0, str(Path(__file__).parent))
from test_tools import data_options, load_tool, run  # noqa: E402


@pytest.fixture(autouse=True)
def mmdet_scope():
    with DefaultScope.overwrite_default_scope('mmdet'):
        yield


@pytest.fixture(scope='module')
def toy(tmp_path_factory):
    root = tmp_path_factory.mktemp('toy_vid')
    make_toy_vid(str(root), num_videos=(1, 2), num_frames=4, size=64)
    return root


@pytest.fixture
def toy_copy(toy, tmp_path):
    """A copy of the toy to break."""
    root = tmp_path / 'toy'
    shutil.copytree(toy, root)
    return root


def val_dataset(root: Path, ann_file='annotations/toy_vid_val.json', test_mode=True):
    data = Config.fromfile(str(DATA_CFG))
    return DATASETS.build(dict(
        type='CocoVIDDataset', data_root=f'{root}/', metainfo=data.metainfo,
        ann_file=str(ann_file), data_prefix=dict(img_path='Data/VID/'), test_mode=test_mode,
        pipeline=data.test_pipeline if test_mode else []))


def frame_path(root: Path, t: int) -> Path:
    return root / 'Data' / 'VID' / 'val' / VAL_VIDEO / f'{t:06d}.JPEG'


# ------------------------------------------------------------------ images
@pytest.mark.parametrize('damage', ['truncated', 'corrupt', 'missing'])
def test_bad_image_through_the_toy_pipeline_names_the_path(toy_copy, damage):
    """mmcv's LoadImageFromFile (inside TransformBroadcaster): a missing file is
    FileNotFoundError with the path; bytes cv2 cannot decode (a JPEG cut in half or not a
    JPEG) are ``AssertionError: failed to load image: <path>``."""
    path = frame_path(toy_copy, 2)
    if damage == 'truncated':
        data = path.read_bytes()
        path.write_bytes(data[:len(data) // 2])
    elif damage == 'corrupt':
        path.write_bytes(b'<html>404 not found</html>')
    else:
        path.unlink()
    dataset = val_dataset(toy_copy)
    dataset[(0, 1)]  # the frames around it load
    error = FileNotFoundError if damage == 'missing' else AssertionError
    with pytest.raises(error, match=f'{VAL_VIDEO}/000002.JPEG'):
        dataset[(0, 2)]


# ------------------------------------------------------------- annotations
def rewrite_val(root: Path, edit) -> Path:
    path = root / 'annotations' / 'toy_vid_val.json'
    data = json.loads(path.read_text())
    edit(data)
    out = root / 'annotations' / 'edited.json'
    out.write_text(json.dumps(data))
    return out


@pytest.fixture
def logs(monkeypatch):
    """What CocoVIDDataset prints (message, level)."""
    messages = []
    monkeypatch.setattr(coco_vid_dataset, 'print_log',
                        lambda msg, *args, level=20, **kw: messages.append((msg, level)))
    return messages


def test_listed_video_without_images_is_skipped_with_a_warning(toy_copy, logs):
    def add_empty(data):
        data['videos'].append(dict(id=77, name='val/empty_video'))
    ann = rewrite_val(toy_copy, add_empty)
    dataset = val_dataset(toy_copy, ann)
    assert dataset.num_videos == 2 and dataset.empty_videos == [77]
    warnings = [msg for msg, level in logs if level == 30]
    assert warnings == [f'{ann}: 1 videos of "videos" have no images, skipped: ids [77]']


def test_bad_boxes_and_unknown_categories_are_counted_and_warned(toy_copy, logs):
    """Training annotations: boxes under one pixel (zero or negative w/h), boxes outside
    their image and category ids missing from ``categories`` are skipped, counted by
    reason in ``skipped_annotations`` and reported in one warning naming the file."""
    def damage(data):
        anns = [a for a in data['annotations'] if a['image_id'] == 1]
        good = anns[0]
        next_id = max(a['id'] for a in data['annotations']) + 1
        for k, change in enumerate([dict(bbox=[5, 5, 0, 10]), dict(bbox=[5, 5, 10, -3]),
                                    dict(bbox=[200, 200, 10, 10]), dict(category_id=99)]):
            data['annotations'].append({**good, 'id': next_id + k, **change})
    ann = rewrite_val(toy_copy, damage)
    clean = val_dataset(toy_copy, test_mode=False)
    dataset = val_dataset(toy_copy, ann, test_mode=False)
    assert dict(dataset.skipped_annotations) == {'size': 2, 'outside': 1,
                                                 'unknown category': 1}
    assert not clean.skipped_annotations
    first = lambda ds: ds.get_video_info(0)['images'][0]['instances']  # noqa: E731
    assert first(dataset) == first(clean)  # the good boxes are kept, the bad ones dropped
    warnings = [msg for msg, level in logs if level == 30]
    assert warnings == [
        f'{ann}: skipped 4 annotations: 1 with category ids not in the file\'s categories '
        '[99], 2 with zero or negative size (w or h < 1 pixel), 1 outside their image']


def test_one_frame_video_predicts_with_itself_as_references(toy_copy):
    """A one-frame video: every stage's reference is the frame itself (the memory pads with
    the current frame), so it runs all stages and predicts."""
    from ssga_mmdet.apis import OnlineVideoDetector

    def one_frame(data):
        keep = {img['id'] for img in data['images']
                if img['video_id'] == 1 and img['frame_id'] == 0}
        data['images'] = [img for img in data['images'] if img['id'] in keep]
        data['annotations'] = [a for a in data['annotations'] if a['image_id'] in keep]
        data['videos'] = [v for v in data['videos'] if v['id'] == 1]
    dataset = val_dataset(toy_copy, rewrite_val(toy_copy, one_frame))
    assert dataset.num_videos == 1 and dataset.get_len_per_video(0) == 1
    model = OnlineVideoDetector(SSGA_CFG, cfg_options={
        'model.ssga_head.test_cfg.delta': 1.0}).model  # delta 1: no early stop
    (idx,) = list(TrackImgSampler(dataset))
    with torch.no_grad():
        frame = model.test_step(pseudo_collate([dataset[idx]]))[0][0]
    assert frame.metainfo['stages_used'] == 4
    assert frame.frame_id == 0 and frame.pred_instances.bboxes.shape[-1] == 4
    assert len(model.memory) == 1


# ------------------------------------------------------------- checkpoints
class Payload:
    """An object from an arbitrary module inside a checkpoint."""


class OpensAFile:
    """Unpickling it would create ``marker`` (what a crafted checkpoint would do)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return open, (self.marker, 'w')


@pytest.fixture
def checkpoints(tmp_path):
    model_state = {'w': torch.zeros(2)}
    ok = tmp_path / 'ok.pth'
    torch.save(dict(state_dict=model_state, meta=dict(seed=0)), ok)
    truncated = tmp_path / 'truncated.pth'
    truncated.write_bytes(ok.read_bytes()[:len(ok.read_bytes()) // 2])
    instance = tmp_path / 'instance.pth'
    torch.save(dict(state_dict=model_state, meta=dict(extra=Payload())), instance)
    marker = tmp_path / 'PWNED'
    crafted = tmp_path / 'crafted.pth'
    torch.save(dict(state_dict=model_state, meta=dict(extra=OpensAFile(marker))), crafted)
    return dict(ok=ok, truncated=truncated, instance=instance, crafted=crafted, marker=marker)


def test_check_checkpoint_names_the_file_and_what_it_refuses(checkpoints):
    check_checkpoint(str(checkpoints['ok']))
    with pytest.raises(CheckpointError, match=r'truncated\.pth: cannot read the checkpoint '
                       r'\(truncated or corrupt\?\)'):
        check_checkpoint(str(checkpoints['truncated']))
    with pytest.raises(CheckpointError, match=r'instance\.pth: refused: it pickles '
                       r'test_reliability\.Payload, which a weights-only load does not allow'):
        check_checkpoint(str(checkpoints['instance']))
    with pytest.raises(CheckpointError, match=r'crafted\.pth: refused: it pickles '
                       r'io\.open'):
        check_checkpoint(str(checkpoints['crafted']))
    assert not checkpoints['marker'].exists()


def test_mmengine_load_checkpoint_stays_weights_only(checkpoints):
    """mmengine's loader (what Runner.load_or_resume calls) refuses the pickled objects
    too, with torch's UnpicklingError (which names no file: hence the tools' check)."""
    import ssga_mmdet.compat  # noqa: F401  (the allow-list)
    from mmengine.runner import CheckpointLoader
    for name in ('instance', 'crafted'):
        with pytest.raises(torch.serialization.pickle.UnpicklingError,
                           match='Weights only load failed'):
            CheckpointLoader.load_checkpoint(str(checkpoints[name]), map_location='cpu',
                                             logger='silent')
    assert not checkpoints['marker'].exists()
    assert CheckpointLoader.load_checkpoint(str(checkpoints['ok']), map_location='cpu',
                                            logger='silent')['meta'] == dict(seed=0)


def test_tools_refuse_truncated_and_unsafe_checkpoints_naming_them(checkpoints, tmp_path):
    test_tool = load_tool('tools/test.py')
    with pytest.raises(CheckpointError, match=r'truncated\.pth: cannot read'):
        test_tool.main([SSGA_CFG, str(checkpoints['truncated'])])
    train_tool = load_tool('tools/train.py')
    with pytest.raises(CheckpointError, match=r'instance\.pth: refused'):
        train_tool.main([SSGA_CFG, '--resume', str(checkpoints['instance']),
                         '--work-dir', str(tmp_path / 'w')])
    with pytest.raises(CheckpointError, match=r'crafted\.pth: refused'):
        train_tool.main([SSGA_CFG, '--work-dir', str(tmp_path / 'w'),
                         '--cfg-options', f'load_from={checkpoints["crafted"]}'])
    # what a user sees on the command line: one line naming the file, nothing run
    code, out = run('tools/test.py', SSGA_CFG, checkpoints['crafted'], check=False)
    assert code != 0
    assert out.strip().splitlines()[-1].startswith(
        f'ssga_mmdet.compat.safe_checkpoint.CheckpointError: {checkpoints["crafted"]}: '
        'refused: it pickles io.open')
    assert not checkpoints['marker'].exists()


# ------------------------------------------------------------- long stream
def test_long_stream_reports_rss_and_latency(capsys):
    tool = load_tool('tools/analysis_tools/long_stream.py')
    result = tool.main([SSGA_CFG, '--num-frames', '12', '--warmup', '4', '--every', '4',
                        '--clip-frames', '3', '--size', '64', '--video-length', '5'])
    out = capsys.readouterr().out
    assert sum(line.startswith('frame ') and 'RSS' in line and 'ms/frame' in line
               for line in out.splitlines()) == 3
    assert 'RSS growth after warm-up (4 frames): ' in out and 'latency drift: ' in out
    assert 'CPU' in result['device'] and result['rss_end_mib'] > 0
    assert set(result) >= {'rss_growth_pct', 'latency_drift_pct', 'calibration_drift_pct'}


# ------------------------------------------------------------- distributed
def test_dist_test_metrics_equal_single_process(tmp_path):
    """tools/dist_test.sh, 2 gloo processes, 2 val videos: TrackImgSampler keeps each video
    on one rank in frame order; the metrics equal a single-process run's exactly."""
    root = tmp_path / 'toy'
    make_toy_vid(str(root), num_videos=(1, 2), num_frames=5, size=128)
    from ssga_mmdet.apis import OnlineVideoDetector
    model = OnlineVideoDetector(SSGA_CFG).model
    ckpt = tmp_path / 'random.pth'
    torch.save(dict(state_dict=model.state_dict(), meta=dict()), ckpt)
    opts = ['--cfg-options', *data_options(root)]

    def results(work_dir):
        """The metrics (VIDMetric's leaderboard json, every subset and protocol, written by
        rank 0 alone: the log's ``<stamp>.json`` was once found written by both ranks at
        once), the stages used and the per-frame predictions of a run."""
        stamp = sorted(p.name for p in work_dir.iterdir() if p.is_dir())[-1]
        metrics = json.loads((work_dir / f'{stamp}.leaderboard.json').read_text())
        stages = json.loads((work_dir / 'stages_used_test.json').read_text())
        with open(work_dir / 'frames.pkl', 'rb') as f:
            frames = pickle.load(f)
        return {k: metrics[k] for k in ('subsets', 'protocols', 'num_images')}, stages, frames

    single_dir, dist_dir = tmp_path / 'single', tmp_path / 'dist'
    run('tools/test.py', SSGA_CFG, ckpt, '--work-dir', single_dir,
        '--out', single_dir / 'frames.pkl', *opts)
    env = dict(os.environ, OMP_NUM_THREADS='1', PYTHON=sys.executable, PORT='29531',
               PYTHONWARNINGS='ignore')
    proc = subprocess.run(['bash', 'tools/dist_test.sh', SSGA_CFG, str(ckpt), '2',
                           '--work-dir', str(dist_dir), '--out', str(dist_dir / 'frames.pkl'),
                           *opts], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    (single, single_stages, single_frames), (dist, dist_stages, dist_frames) = (
        results(single_dir), results(dist_dir))
    assert single['num_images'] == 10 and 'bbox_mAP_50' in single['subsets']['all']
    assert dist == single
    assert sum(len(f['pred_instances']['bboxes']) for f in single_frames) > 0
    assert dist_stages == single_stages and len(single_stages['per_frame']) == 10
    assert [(f['video_id'], f['frame_id']) for f in dist_frames] == [
        (v, t) for v in (1, 2) for t in range(5)]
    for a, b in zip(single_frames, dist_frames):
        assert a['img_path'] == b['img_path']
        for key in ('bboxes', 'scores', 'labels'):
            assert torch.equal(a['pred_instances'][key], b['pred_instances'][key])


# ------------------------------------------------------------------ resume
def train_killed_and_resumed(tmp_path, *options):
    """The toy SSGA config, 8 iterations from a random base (seed 0) with ``options`` added
    to the --cfg-options, trained twice side by side: once whole, once killed with SIGKILL
    (its process group: any dataloader workers too) once iteration 4's checkpoint is
    written, then resumed with --resume. Returns both runs' iteration 8 checkpoints."""
    import signal
    import time

    root = tmp_path / 'toy'
    make_toy_vid(str(root), num_videos=(2, 1), num_frames=6, size=128)
    opts = ['--cfg-options', *data_options(root), 'train_cfg.max_iters=8',
            'train_cfg.val_begin=1000', 'default_hooks.checkpoint.interval=4',
            'default_hooks.checkpoint.max_keep_ckpts=3', *options]
    env = dict(os.environ, OMP_NUM_THREADS='1', PYTHONWARNINGS='ignore')
    whole, killed = tmp_path / 'whole', tmp_path / 'killed'

    def train(work_dir, *extra):
        return ['tools/train.py', SSGA_CFG, '--work-dir', str(work_dir), *extra, *opts]

    def start(work_dir):
        with open(tmp_path / f'{work_dir.name}.out', 'w') as out:
            return subprocess.Popen([sys.executable, *train(work_dir)], cwd=REPO, env=env,
                                    stdout=out, stderr=subprocess.STDOUT,
                                    start_new_session=True)

    procs = [start(whole), start(killed)]
    try:
        deadline = time.time() + 300
        # written once iter_4.pth is saved; killed between its open and its write it would
        # name no checkpoint (mmengine's, not what this test is about): wait for the name
        last = killed / 'last_checkpoint'
        while not (last.exists() and last.read_text().strip()):
            assert procs[1].poll() is None and time.time() < deadline, 'no checkpoint written'
            time.sleep(0.05)
        os.killpg(procs[1].pid, signal.SIGKILL)
        procs[1].wait()
        assert procs[0].wait(timeout=300) == 0, (tmp_path / 'whole.out').read_text()[-4000:]
    finally:
        for proc in procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    assert not (killed / 'iter_8.pth').exists()
    _, out = run(*train(killed, '--resume'))
    assert 'resumed' in out and 'iter: 4' in out
    return (torch.load(whole / 'iter_8.pth', weights_only=False),
            torch.load(killed / 'iter_8.pth', weights_only=False))


def assert_same_training_state(whole: dict, resumed: dict) -> None:
    """Bit for bit: the weights, the optimizer state and the iteration."""
    assert whole['state_dict'].keys() == resumed['state_dict'].keys()
    for key, value in whole['state_dict'].items():
        assert torch.equal(value, resumed['state_dict'][key]), key
    assert whole['optimizer']['state'].keys() == resumed['optimizer']['state'].keys()
    for a, b in zip(whole['optimizer']['state'].values(),
                    resumed['optimizer']['state'].values()):
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert whole['meta']['iter'] == resumed['meta']['iter'] == 8


def test_training_killed_mid_way_resumes_to_the_same_weights(tmp_path):
    """In-process data loading (num_workers=0): the run killed once iteration 4's
    checkpoint is written and resumed with --resume ends with exactly (bit for bit) the
    weights and optimizer state of an uninterrupted run. mmengine re-seeds from the
    checkpoint's seed and advances the dataloader past the 4 trained iterations
    (DefaultSampler's order depends only on seed and epoch; the skipped batches go through
    the pipeline again, so the random reference sampling and flips replay the same draws)."""
    assert_same_training_state(*train_killed_and_resumed(tmp_path))


def test_training_killed_mid_way_resumes_with_dataloader_workers(tmp_path):
    """As above with 2 persistent dataloader workers (the config's own loading): bit for
    bit equal again. The pipeline's draws (reference sampling, flips) now come from the
    workers' generators, which mmengine's ``worker_init_fn`` seeds from seed, rank and
    worker id (seed + 2 * rank + worker id) whenever workers start, so the resumed run's
    workers start as the uninterrupted run's did. The batches go to the workers in turn
    (torch restarts the turn at every epoch), and the dataloader advance on resume sends
    the 4 trained batches through them again, so each worker has drawn for the same batches
    when iteration 5 is loaded. 11 key frames, batch 4: the 8 iterations cross two epoch
    ends, which persistent workers live through without re-seeding, in both runs alike."""
    assert_same_training_state(*train_killed_and_resumed(
        tmp_path, 'train_dataloader.num_workers=2', 'train_dataloader.persistent_workers=True'))


def test_resume_from_a_truncated_latest_checkpoint_names_it(checkpoints, tmp_path):
    work_dir = tmp_path / 'w'
    work_dir.mkdir()
    shutil.copy(checkpoints['truncated'], work_dir / 'iter_4.pth')
    (work_dir / 'last_checkpoint').write_text(str(work_dir / 'iter_4.pth'))
    train_tool = load_tool('tools/train.py')
    with pytest.raises(CheckpointError, match=r'iter_4\.pth: cannot read the checkpoint'):
        train_tool.main([SSGA_CFG, '--resume', '--work-dir', str(work_dir)])
