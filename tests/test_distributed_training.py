"""Distributed training (tools/dist_train.sh, 2 gloo processes on CPU) against one process
on the same global batch, number for number."""
import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import torch
from mmengine.dist import get_rank
from mmengine.hooks import Hook
from mmengine.model import is_model_wrapper
from mmengine.registry import HOOKS

from ssga_mmdet.toy_vid import make_toy_vid

sys.path.insert(0, str(Path(__file__).parent))
from test_tools import data_options, load_tool  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SSGA_CFG = REPO / 'configs/ssga/ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py'
ITERS = 3
# What differs between 1 and 2 processes, removed (see the test's docstring).
HELD_EQUAL = [
    'train_dataloader.dataset.pipeline.0.sampling=nearest',  # references: not random.sample
    'train_dataloader.dataset.pipeline.1.transforms.3.prob=0.0',  # RandomFlip off
    # stage targets: IoU 0.3, and every GT's best-overlapping object positive, so that a
    # random base has positives (loss_bbox > 0) whatever its draws (they change with the
    # head's size: the base is initialised after the whole model is built), and
    # pos_fraction 1 so that RandomSampler keeps every object (128 >= 100 per image)
    # instead of drawing from each process's own torch generator
    *(f'model.detector.train_cfg.rcnn.assigner.{k}=0.3' for k in ('pos_iou_thr', 'neg_iou_thr')),
    'model.detector.train_cfg.rcnn.assigner.min_pos_iou=0.01',
    'model.detector.train_cfg.rcnn.assigner.match_low_quality=True',
    'model.detector.train_cfg.rcnn.sampler.pos_fraction=1.0',
    'model.adapter.stage_iou_thrs=None',  # the assigner above at every stage
    'param_scheduler=[]',  # constant lr 5e-4: the warm-up's 5e-6 would move nothing
]
LOSS_RTOL = 1e-5  # float32 sums in another order differ by ~1e-7 relative
WEIGHT_ATOL = 1e-5  # while 3 steps at lr 5e-4 move the weights by ~1.5e-3


@HOOKS.register_module(force=True)
class RankRecorder(Hook):
    """On every rank: the trainable weights before the first iteration (``init<r>.pth``)
    and, per iteration, the rank's log_vars (its own losses: mmengine logs rank 0's only)
    with the key frames of its batch (``rank<r>.jsonl``), in the work dir. The training
    processes import it through the test config's ``custom_imports``."""

    def before_train(self, runner):
        model = runner.model.module if is_model_wrapper(runner.model) else runner.model
        torch.save(model.ssga_head.state_dict(),
                   Path(runner.work_dir) / f'init{get_rank()}.pth')

    def after_train_iter(self, runner, batch_idx, data_batch=None, outputs=None):
        frames = [Path(sample.get_key_frames()[0].img_path).relative_to(
            runner.train_dataloader.dataset.data_root).as_posix()
            for sample in data_batch['data_samples']]
        record = dict(iter=runner.iter + 1, frames=frames,
                      losses={k: v.item() for k, v in outputs.items()})
        with open(Path(runner.work_dir) / f'rank{get_rank()}.jsonl', 'a') as f:
            f.write(json.dumps(record) + '\n')


def recorded(work_dir: Path, rank: int) -> list:
    return [json.loads(line) for line in
            (work_dir / f'rank{rank}.jsonl').read_text().splitlines()]


def logged(work_dir: Path) -> list:
    """The iterations of mmengine's ``vis_data/scalars.json`` (window size 1: per
    iteration, not smoothed)."""
    (path,) = work_dir.glob('*/vis_data/scalars.json')
    return [json.loads(line) for line in path.read_text().splitlines()]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def test_two_gloo_processes_train_as_one_on_the_same_global_batch(tmp_path):
    """The toy SSGA config from a random base (seed 0), 3 iterations: 2 gloo processes x
    batch 2 (tools/dist_train.sh) against 1 process x batch 4 (tools/train.py, run in this
    process meanwhile).

    Held equal, so that what differs is the distribution alone:
    - the samples: mmengine's DefaultSampler shuffles with the same seed in both runs and
      gives rank r ``indices[r::2]``, so iteration k of both runs trains the same 4 key
      frames (asserted: rank 0 the 1st and 3rd, rank 1 the 2nd and 4th). 16 key frames:
      the 3 iterations stay in the first epoch (an epoch's end pads differently);
    - the key frames: CocoVIDDataset has one sample per key frame (``key_frame_id`` set),
      so PastRefFrameSample draws none;
    - the pipeline's draws: references ``sampling='nearest'``, RandomFlip ``prob=0``.
      Random, they would differ: every process seeds Python's and numpy's generators with
      seed 0, so rank 1 repeats rank 0's draws for its samples where the single process
      draws on;
    - the model's draws: the stage targets' RandomSampler keeps every object
      (``pos_fraction=1``; IoU 0.3 and each GT's best match give the random base positives,
      so loss_bbox is compared too). The frozen base runs in eval mode (BN with running
      statistics), so an image's objects do not depend on the batch; the trainable weights
      start equal
      (asserted; DDP also broadcasts rank 0's);
    - the lr: constant 5e-4 (no warm-up from 5e-6), so 3 steps move weights by 1.5e-3.

    What differs: the losses are per rank. mmengine's ``parse_losses`` does not
    all-reduce, so the dist run's log (scalars.json) holds rank 0's loss on its 2 samples.
    The bbox head averages loss_cls and loss_bbox over the rank's own sampled RoIs
    (avg_factor = sampled RoIs, not positives), and DDP averages the ranks' gradients.
    That equals one process's mean over the global batch because every image has the same
    number of sampled RoIs (its 100 objects, 200 per rank). With unequal counts
    (a base that keeps fewer than ``num_objects`` objects after NMS on some images), DDP's
    equal-weight average of the per-rank means would not be the mean over all RoIs, and
    the losses and gradients would differ.
    So per iteration and per key, the mean of the 2 ranks' losses equals the single
    process's up to float32 sums in another order, hence ``LOSS_RTOL`` = 1e-5; the gradient
    norm (logged after the all-reduce) likewise. The final weights agree within
    ``WEIGHT_ATOL`` = 1e-5: the largest difference is in a zero-initialised weight, as
    AdamW divides each step by the
    gradient's running RMS and so turns a float32 difference in a small gradient into a
    relative difference of its step. The frozen base stays bit for bit equal.
    """
    root = tmp_path / 'toy'
    make_toy_vid(str(root), num_videos=(2, 2), num_frames=8, size=128)
    cfg = tmp_path / 'ssga_recorded.py'
    cfg.write_text(
        f"_base_ = ['{SSGA_CFG}']\n"
        "custom_imports = dict(imports=['ssga_mmdet', 'test_distributed_training'], "
        "allow_failed_imports=False)\n"
        "custom_hooks = [dict(type='DynamicStopHook'), dict(type='RankRecorder')]\n"
        # no colour jitter: its draws (channel swaps included) come from each process's numpy
        # state, and it has no off switch as RandomFlip has (HELD_EQUAL)
        "train_pipeline = [dict(p, transforms=[t for t in p['transforms'] "
        "if t['type'] != 'PhotoMetricDistortion']) if p['type'] == 'TransformBroadcaster' "
        "else p for p in _base_.train_pipeline]\n"
        "train_dataloader = dict(dataset=dict(pipeline=train_pipeline))\n")
    # 2 val videos: TrackImgSampler wants a video per rank (the val loader is built, not run)
    opts = [*data_options(root), f'train_cfg.max_iters={ITERS}', 'train_cfg.val_begin=1000',
            f'default_hooks.checkpoint.interval={ITERS}',
            'default_hooks.logger.interval=1', 'log_processor.window_size=1', *HELD_EQUAL]
    single, dist = tmp_path / 'single', tmp_path / 'dist'
    env = dict(os.environ, OMP_NUM_THREADS='1', PYTHON=sys.executable,
               PORT=str(free_port()), PYTHONWARNINGS='ignore',
               PYTHONPATH=os.pathsep.join([str(Path(__file__).parent),
                                           os.environ.get('PYTHONPATH', '')]))
    with open(tmp_path / 'dist.out', 'w') as out:
        proc = subprocess.Popen(
            ['bash', 'tools/dist_train.sh', str(cfg), '2', '--work-dir', str(dist),
             '--cfg-options', *opts, 'train_dataloader.batch_size=2'],
            cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:  # the single process meanwhile, in this one (its imports are done)
        load_tool('tools/train.py').main([str(cfg), '--work-dir', str(single),
                                          '--cfg-options', *opts,
                                          'train_dataloader.batch_size=4'])
        assert proc.wait(timeout=600) == 0, (tmp_path / 'dist.out').read_text()[-4000:]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()

    one, rank0, rank1 = recorded(single, 0), recorded(dist, 0), recorded(dist, 1)
    assert [r['iter'] for r in one] == [r['iter'] for r in rank0] == list(range(1, ITERS + 1))
    single_log, dist_log = logged(single), logged(dist)
    assert len(single_log) == len(dist_log) == ITERS
    for a, r0, r1, log_a, log_d in zip(one, rank0, rank1, single_log, dist_log):
        assert r0['frames'] == a['frames'][0::2] and r1['frames'] == a['frames'][1::2]
        assert log_a['loss'] == a['losses']['loss']
        assert log_d['loss'] == r0['losses']['loss']  # the dist log: rank 0's loss alone
        assert abs(log_d['grad_norm'] - log_a['grad_norm']) <= LOSS_RTOL * log_a['grad_norm']
        assert a['losses'].keys() == r0['losses'].keys() == r1['losses'].keys()
        for key, value in a['losses'].items():
            mean = (r0['losses'][key] + r1['losses'][key]) / 2
            assert abs(mean - value) <= LOSS_RTOL * max(1.0, abs(value)), (a['iter'], key)
    assert any(r['losses']['s1.loss_bbox'] > 0 for r in one)  # the regression is compared too

    init = torch.load(single / 'init0.pth')
    for rank in (0, 1):
        assert all(torch.equal(v, torch.load(dist / f'init{rank}.pth')[k])
                   for k, v in init.items())
    a = torch.load(single / f'iter_{ITERS}.pth', weights_only=False)['state_dict']
    b = torch.load(dist / f'iter_{ITERS}.pth', weights_only=False)['state_dict']
    assert a.keys() == b.keys()
    for key, value in a.items():
        if key.startswith('ssga_head.'):
            assert torch.allclose(value, b[key], rtol=0, atol=WEIGHT_ATOL), key
        else:  # the frozen base
            assert torch.equal(value, b[key]), key
    moved = max((a[f'ssga_head.{k}'] - v).abs().max().item() for k, v in init.items())
    assert moved > 100 * WEIGHT_ATOL
