"""Test (and evaluate) a detector: an SSGA config or a plain mmdet config (mmdet's flags).

    python tools/test.py CONFIG CHECKPOINT [--work-dir DIR] [--out results.pkl|results.json]
                         [--show] [--show-dir DIR] [--wait-time S] [--cfg-options k=v ...]
                         [--launcher none|pytorch|slurm|mpi]

- ``VIDMetric`` (and ``CocoMetric`` with ``--out *.json``) without an ``outfile_prefix`` get
  ``<work_dir>/<timestamp>``, the timestamp of this run's log folder, so the leaderboard
  (``.leaderboard.md`` / ``.leaderboard.json``) and raw detections (``.bbox.json``) land in
  the work dir.
- ``--out x.pkl``: every predicted frame as a dict (``img_id``, ``img_path``, ``video_id``,
  ``frame_id``, ... and ``pred_instances`` with ``bboxes`` (N, 4) xyxy in original-image
  pixels, ``scores``, ``labels``), ground truth stripped, in video and frame order (mmdet's
  ``DumpDetResults`` format; for plain image detectors it is mmdet's ``DumpDetResults``).
  ``--out x.json``: the metric's raw detections in COCO results format (a copy of
  ``<outfile_prefix>.bbox.json``: image_id, category_id, bbox xywh, score).
- ``--show-dir DIR``: drawn frames in ``<work_dir>/<timestamp>/DIR/<video>/<frame>``. A
  config's ``DetVisualizationHook`` is replaced by the plugin's ``VideoDetVisualizationHook``
  (the same drawing): mmdet's cannot draw ``TrackDataSample``s and names files by basename
  only, so the frames of different videos would overwrite each other; other hooks are kept.
"""
import argparse
import os
import os.path as osp
import shutil
import sys
from typing import List, Sequence

from mmengine.dist import all_gather_object, is_main_process
from mmengine.evaluator import DumpResults
from mmengine.logging import print_log
from mmengine.structures import BaseDataElement

from mmdet.evaluation import DumpDetResults
from mmdet.utils import setup_cache_size_limit_of_dynamo

sys.path.insert(0, osp.dirname(osp.abspath(__file__)))
from train import (add_common_args, build_runner, check_local_checkpoint,  # noqa: E402
                   close_distributed, load_config)

PREFIX_METRICS = ('VIDMetric', 'CocoMetric')  # metrics whose outfile_prefix test.py fills


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description='Test (and evaluate) a detector')
    parser.add_argument('config', help='test config file path')
    parser.add_argument('checkpoint', help='checkpoint file')
    parser.add_argument('--work-dir', help='where the log, metrics and leaderboard go')
    parser.add_argument('--out', help='dump predictions: .pkl (per-frame results) or .json '
                        '(COCO results format, the metric\'s raw json)')
    parser.add_argument('--show', action='store_true',
                        help='show results in a window (needs a display and a GUI backend)')
    parser.add_argument('--show-dir', help='save drawn frames to '
                        '<work_dir>/<timestamp>/SHOW_DIR')
    parser.add_argument('--wait-time', type=float, default=2, help='seconds per shown frame')
    add_common_args(parser)
    args = parser.parse_args(argv)
    os.environ.setdefault('LOCAL_RANK', str(args.local_rank))
    if args.out is not None and not args.out.endswith(('.pkl', '.pickle', '.json')):
        parser.error(f'--out must end with .pkl, .pickle or .json, got {args.out}')
    return args


def is_video_config(cfg) -> bool:
    """Whether the config tests a video detector (TrackDataSample outputs)."""
    sampler = cfg.get('test_dataloader', {}).get('sampler', {}).get('type', '')
    model = cfg.get('model', {}).get('type', '')
    return str(sampler).endswith('TrackImgSampler') or str(model).endswith('VideoDetector')


def enable_visualization(cfg, args) -> None:
    hooks = cfg.get('default_hooks', {})
    if 'visualization' not in hooks:
        raise RuntimeError('--show/--show-dir need default_hooks.visualization in the config, '
                           'e.g. visualization=dict(type="DetVisualizationHook")')
    hook = hooks['visualization']
    if str(hook.get('type')).split('.')[-1] == 'DetVisualizationHook':
        # mmdet's hook cannot draw TrackDataSamples and names files by their basename, so
        # frames of different videos (000000.JPEG, ...) overwrite each other
        import ssga_mmdet.engine.video_visualization_hook  # noqa: F401  (registers it)
        hook['type'] = 'VideoDetVisualizationHook'
    hook['draw'] = True
    if args.show:
        hook.update(show=True, wait_time=args.wait_time)
    if args.show_dir:
        hook['test_out_dir'] = args.show_dir


class DumpFrameResults(DumpResults):
    """``DumpResults`` that writes one dict per predicted frame.

    Video samples (``TrackDataSample`` dicts) are split into their frames; ground truth is
    dropped. Unlike ``BaseMetric`` it keeps every frame (a video dataset's length counts
    videos) and orders them by (video_id, frame_id), one entry per image.
    """

    def process(self, data_batch, data_samples: Sequence[dict]) -> None:
        for sample in data_samples:
            if isinstance(sample, BaseDataElement):
                sample = sample.to_dict()
            frames = sample.get('video_data_samples', [sample])
            for frame in frames:
                if isinstance(frame, BaseDataElement):
                    frame = frame.to_dict()
                if 'pred_instances' not in frame:
                    continue
                frame = {k: v for k, v in frame.items()
                         if k not in ('gt_instances', 'ignored_instances', 'instances')}
                self.results.append(_to_cpu(frame))

    def evaluate(self, size: int) -> dict:
        return super().evaluate(sum(all_gather_object(len(self.results))))

    def compute_metrics(self, results: List[dict]) -> dict:
        unique = {}
        for frame in results:
            unique.setdefault(frame.get('img_id', len(unique)), frame)
        ordered = sorted(unique.values(),
                         key=lambda f: (f.get('video_id', 0), f.get('frame_id', 0)))
        return super().compute_metrics(ordered)


def _to_cpu(value):
    if hasattr(value, 'detach'):
        return value.detach().cpu()
    if isinstance(value, dict):
        return {k: _to_cpu(v) for k, v in value.items()}
    return value


def set_outfile_prefixes(metrics, prefix: str, json_out: bool) -> List[str]:
    """Give the metrics that write files a prefix in the work dir; returns the prefixes of
    the metrics that write ``.bbox.json``."""
    prefixes = []
    for metric in metrics:
        name = type(metric).__name__
        if name not in PREFIX_METRICS or not hasattr(metric, 'outfile_prefix'):
            continue
        if metric.outfile_prefix is None and (name == 'VIDMetric' or json_out):
            metric.outfile_prefix = prefix
            print_log(f'{name} writes its files to {prefix}.*', logger='current')
        if metric.outfile_prefix is not None:
            prefixes.append(metric.outfile_prefix)
    return prefixes


def main(argv=None):
    args = parse_args(argv)
    setup_cache_size_limit_of_dynamo()
    if '://' not in args.checkpoint and not osp.isfile(args.checkpoint):
        raise FileNotFoundError(f'checkpoint not found: {args.checkpoint}')
    check_local_checkpoint(args.checkpoint)
    cfg = load_config(args.config, args.cfg_options, args.launcher, args.work_dir)
    cfg.work_dir = osp.abspath(cfg.work_dir)
    cfg.load_from = args.checkpoint
    if args.show or args.show_dir:
        enable_visualization(cfg, args)

    runner = build_runner(cfg)
    metrics = runner.test_evaluator.metrics
    prefixes = set_outfile_prefixes(metrics, osp.join(runner.work_dir, runner.timestamp),
                                    json_out=bool(args.out and args.out.endswith('.json')))
    if args.out is not None and args.out.endswith('.json') and not prefixes:
        raise RuntimeError(f'--out {args.out}: no VIDMetric or CocoMetric in test_evaluator '
                           'writes a .bbox.json; use --out results.pkl')
    if args.out is not None and not args.out.endswith('.json'):
        dump = DumpFrameResults if is_video_config(cfg) else DumpDetResults
        metrics.append(dump(out_file_path=args.out))

    runner.test()

    if args.out is not None and args.out.endswith('.json') and is_main_process():
        shutil.copyfile(f'{prefixes[0]}.bbox.json', args.out)
        print_log(f'raw detections (COCO results format) written to {args.out}',
                  logger='current')


if __name__ == '__main__':
    finished = False
    try:
        main()
        finished = True
    finally:
        close_distributed(finished)
