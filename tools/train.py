"""Train a detector: an SSGA config or a plain mmdet config (same flags as mmdet's train.py).

    python tools/train.py CONFIG [--work-dir DIR] [--resume [CKPT]] [--amp] [--auto-scale-lr]
                          [--cfg-options k=v ...] [--launcher none|pytorch|slurm|mpi]

SSGA configs import the plugin through their ``custom_imports``; this script imports it too
(for the checkpoint shim that lets mmengine checkpoints load under torch >= 2.6), which also
registers the plugin's modules, so a plain mmdet config may use e.g. ``VIDMetric``.
Distributed runs without CUDA (``--launcher pytorch`` from ``tools/dist_train.sh``) use the
gloo backend: see ``setup_cpu_distributed``.
"""
import argparse
import os
import os.path as osp
from datetime import timedelta

import torch
from mmengine.config import Config, DictAction
from mmengine.logging import print_log
from mmengine.registry import RUNNERS
from mmengine.runner import Runner
from mmengine.runner.checkpoint import find_latest_checkpoint

from mmdet.utils import setup_cache_size_limit_of_dynamo

# Lets mmengine's own checkpoints load under torch >= 2.6 (weights_only) for every config,
# plain mmdet ones too (and registers the plugin's modules, as custom_imports would).
import ssga_mmdet.compat  # noqa: F401,E402
from ssga_mmdet.compat.safe_checkpoint import check_checkpoint  # noqa: E402

CFG_OPTIONS_HELP = (
    'override config settings, key=value pairs merged into the config, e.g. '
    'train_cfg.max_epochs=2 or key="[a,b]" for a list (quotes needed, no spaces)')


def add_common_args(parser: argparse.ArgumentParser) -> None:
    """Flags train.py and test.py share (as mmdet's tools)."""
    parser.add_argument('--cfg-options', nargs='+', action=DictAction, help=CFG_OPTIONS_HELP)
    parser.add_argument('--launcher', choices=['none', 'pytorch', 'slurm', 'mpi'],
                        default='none', help='job launcher')
    # torch.distributed.launch passes --local-rank (torch >= 2.0), older ones --local_rank
    parser.add_argument('--local_rank', '--local-rank', type=int, default=0)


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description='Train a detector (SSGA or plain mmdet)')
    parser.add_argument('config', help='train config file path')
    parser.add_argument('--work-dir', help='where logs and checkpoints go')
    parser.add_argument('--amp', action='store_true', help='automatic mixed precision')
    parser.add_argument('--auto-scale-lr', action='store_true',
                        help='scale the lr by total batch size / auto_scale_lr.base_batch_size')
    parser.add_argument('--resume', nargs='?', type=str, const='auto',
                        help='resume from CKPT; without a path, from the latest checkpoint '
                        'in the work dir')
    add_common_args(parser)
    args = parser.parse_args(argv)
    os.environ.setdefault('LOCAL_RANK', str(args.local_rank))
    return args


def load_config(path: str, cfg_options, launcher: str, work_dir=None) -> Config:
    """The config with CLI overrides; work dir: --work-dir > config > ./work_dirs/<name>."""
    if not osp.isfile(path):
        raise FileNotFoundError(f'config file not found: {path}')
    cfg = Config.fromfile(path)
    cfg.launcher = launcher
    if cfg_options is not None:
        cfg.merge_from_dict(cfg_options)
    if work_dir is not None:
        cfg.work_dir = work_dir
    elif cfg.get('work_dir') is None:
        cfg.work_dir = osp.join('./work_dirs', osp.splitext(osp.basename(path))[0])
    return cfg


def setup_cpu_distributed(cfg: Config) -> None:
    """Make ``--launcher pytorch`` work where CUDA is absent.

    mmengine's ``init_dist`` calls ``torch.cuda.set_device`` whatever the backend, which fails
    without CUDA, and wraps the model in DDP with ``device_ids=[LOCAL_RANK]``, which DDP
    rejects for CPU modules. So, without CUDA, the process group is started here with gloo
    (mmengine then skips its own ``init_dist``) and DDP gets ``device_ids=None``. An nccl
    backend in ``env_cfg.dist_cfg`` (mmdet's default) is replaced by gloo; ``mpi`` is kept.
    With CUDA nothing changes: mmengine uses ``env_cfg.dist_cfg``.
    """
    if cfg.launcher == 'none' or torch.cuda.is_available():
        return
    if cfg.launcher != 'pytorch':
        raise RuntimeError(f'--launcher {cfg.launcher} without CUDA is not supported; use '
                           'tools/dist_train.sh / dist_test.sh (torchrun, --launcher pytorch)')
    import torch.distributed as dist
    dist_cfg = cfg.setdefault('env_cfg', {}).setdefault('dist_cfg', {})
    backend = dist_cfg.get('backend', 'nccl')
    if backend == 'nccl':
        backend = 'gloo'
        dist_cfg['backend'] = backend
    if not dist.is_initialized():
        timeout = dist_cfg.get('timeout')  # seconds, as mmengine reads it
        kwargs = {} if timeout is None else dict(timeout=timedelta(seconds=timeout))
        dist.init_process_group(backend=backend, **kwargs)
    if cfg.get('model_wrapper_cfg') is None:
        cfg.model_wrapper_cfg = dict(
            type='MMDistributedDataParallel', device_ids=None, broadcast_buffers=False,
            find_unused_parameters=cfg.get('find_unused_parameters', False))
    print_log(f'no CUDA: distributed {cfg.launcher} run on CPU with the {backend} backend, '
              f'rank {dist.get_rank()} of {dist.get_world_size()}', logger='current')


def close_distributed(finished: bool = True) -> None:
    """Leave the process group before the process exits: a gloo run that exits with it open
    can abort while its threads are torn down ("terminate called without an active
    exception"), after its work is done. A rank that finished waits for the others first:
    rank 0 writes the results after the last collective, and a test run aborted that way
    once though the group was destroyed, most likely the other rank closing its connections
    under it; a rank that failed does not wait (the others may never arrive)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        if finished:
            torch.distributed.barrier()
        torch.distributed.destroy_process_group()


def check_local_checkpoint(path) -> None:
    """A truncated, corrupt or refused (non-allow-listed pickle) local checkpoint fails
    here with a message naming the file (torch's name none); URLs are left to mmengine."""
    if path and '://' not in str(path) and osp.isfile(path):
        check_checkpoint(path)


def build_runner(cfg: Config):
    setup_cpu_distributed(cfg)
    if 'runner_type' in cfg:
        return RUNNERS.build(cfg)
    return Runner.from_cfg(cfg)


def main(argv=None):
    args = parse_args(argv)
    setup_cache_size_limit_of_dynamo()
    cfg = load_config(args.config, args.cfg_options, args.launcher, args.work_dir)

    if args.amp:
        if not torch.cuda.is_available():
            raise RuntimeError('--amp needs a GPU (mmengine\'s AmpOptimWrapper); none found')
        if cfg.optim_wrapper.get('type', 'OptimWrapper') == 'AmpOptimWrapper':
            print_log('AMP is already enabled in the config', logger='current')
        cfg.optim_wrapper.type = 'AmpOptimWrapper'
        cfg.optim_wrapper.setdefault('loss_scale', 'dynamic')
    if args.auto_scale_lr:
        scale = cfg.get('auto_scale_lr')
        if not scale or 'base_batch_size' not in scale:
            raise RuntimeError('--auto-scale-lr needs auto_scale_lr=dict(base_batch_size=...) '
                               'in the config (mmdet configs inherit it from their schedule)')
        cfg.auto_scale_lr.enable = True
    if args.resume == 'auto':
        cfg.resume, cfg.load_from = True, None
    elif args.resume is not None:
        if '://' not in args.resume and not osp.isfile(args.resume):
            raise FileNotFoundError(f'--resume checkpoint not found: {args.resume}')
        cfg.resume, cfg.load_from = True, args.resume
    check_local_checkpoint(cfg.get('load_from') or (
        find_latest_checkpoint(cfg.work_dir) if cfg.get('resume') else None))

    build_runner(cfg).train()


if __name__ == '__main__':
    finished = False
    try:
        main()
        finished = True
    finally:
        close_distributed(finished)
