"""Online speed of a video model (SSGA, SELSA, ...) and of its base detector, side by side,
in one run; with ``--breakdown`` also where an SSGA frame's time goes, part by part.

    python tools/analysis_tools/benchmark.py CONFIG [CHECKPOINT] [--num-frames 200]
        [--warmup 20] [--deltas 1.0 0.9 0.8 0.7 0.5] [--max-stages N] [--repeats 1]
        [--threads 1 2] [--synthetic 600x1000] [--breakdown] [--plot fps.png]
        [--out-json fps.json] [--device cuda:0] [--cfg-options k=v ...]

What is timed (the paper's protocol): batch 1, one frame at a time in video order, model
forward + post-processing only. The frames (the config's test set in video order, as
``TrackImgSampler`` gives them, the sequence repeated when the set is shorter; or with
``--synthetic HxW`` random images of that input size, one video, no dataset read) are
preprocessed (pipeline + data preprocessor, moved to the device) BEFORE any timing, so
reading, decoding, resizing and normalising are excluded. The first ``--warmup`` frames of
every run are untimed. On GPU each frame ends with ``torch.cuda.synchronize``. The runs
are interleaved frame by frame: each frame goes through the base, the matched base and the
video model at each delta (each delta with its own memory) before the next frame, so a
machine that slows down slows all of them alike. With ``--repeats R`` the frames are passed
R times and each figure is the median of the passes' mean ms/frame.

- The video model: ``model(inputs, data_samples, mode='predict')`` on each frame, memory
  reset before each run. For an SSGA model (one with ``ssga_head``): the base detector, the
  stages that run (stopping early once two stages agree more than delta), the memory update
  and rescaled detections; one run per delta, with the stages each frame used (its
  ``metainfo['stages_used']``).
- Base: the detector wrapped inside the video model, ``model.detector.predict`` on the same
  preprocessed frames as single-frame ``DetDataSample``s: the plain mmdet detector with the
  weights the video model runs on (its own post-processing, no memory, no stages).
- Matched base (two-stage detectors whose adapter refines ``num_objects`` proposals): the
  same detector with ``test_cfg.rpn.max_per_img = num_objects``, i.e. its box head on as
  many proposals as the video model's base part. A video model that keeps fewer proposals
  than mmdet's test_cfg saves box-head time that its head did not earn, so its ratio to the
  matched base is the cost of the head; both are printed.

Also printed: the memory a stored frame takes (the tensors ``ssga_head.remember`` keeps, at
the frames' input size). ``--breakdown`` profiles the SSGA runs (``torch.profiler``, CPU
time, or device time on CUDA) and prints per stage the time of each part the head labels
(RoI extraction, local and global projection, attention, combine + sigma, classifier and
regressor, box conversion, stop criterion) in ms per frame and in % of the base detector
profiled the same way. Every figure is printed with the device it was measured on.
"""
import argparse
import contextlib
import copy
import itertools
import json
import platform
import statistics
import time
from collections import defaultdict
from typing import Callable, Dict, List, Optional

import torch
from mmengine.config import DictAction
from mmengine.dataset import pseudo_collate

from mmdet.datasets.samplers import TrackImgSampler
from mmdet.registry import DATASETS
from mmdet.structures import DetDataSample, TrackDataSample
from ssga_mmdet.apis import OnlineVideoDetector  # also lets mmengine checkpoints load
from ssga_mmdet.models.ssga import global_local_stage as part_labels
from ssga_mmdet.models.ssga import stepwise_gla_head as stage_labels

# The parts StepwiseGLAHead and GlobalLocalStage label for torch.profiler (record_function),
# in the order a stage runs them, with the names the breakdown prints.
PARTS = ((stage_labels.ROI_EXTRACTION, 'RoI extraction'),
         (stage_labels.NEIGHBOUR_MATCH, 'neighbour match'),
         (part_labels.LOCAL, 'local projection'),
         (part_labels.GLOBAL, 'global projection'),
         (part_labels.ATTENTION, 'attention'),
         (part_labels.SIGMA, 'combine + sigma'),
         (part_labels.HEADS, 'classifier + regressor'),
         (stage_labels.BOX_CONVERSION, 'box conversion'),
         (stage_labels.STOP, 'stop criterion'))
STAGE, HEAD, REMEMBER = stage_labels.STAGE, stage_labels.HEAD, stage_labels.REMEMBER
FRAME = 'benchmark/frame'
LABELS = {FRAME, HEAD, REMEMBER} | {label for label, _ in PARTS}
OPS = 'ops'  # profile_parts' key prefix of operator counts
FLOPS = 'flops'  # and of floating-point operations
SDPA = 'aten::scaled_dot_product_attention'  # whose FLOPs torch.profiler does not count


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description='Online FPS of a video model vs its base')
    parser.add_argument('config', help='video model config file (SSGA, SELSA, ...)')
    parser.add_argument('checkpoint', nargs='?', help='checkpoint (random weights if '
                        'omitted: speed of the base is right, stages used are not)')
    parser.add_argument('--num-frames', type=int, default=200, help='timed frames per run')
    parser.add_argument('--warmup', type=int, default=20, help='untimed frames first')
    parser.add_argument('--deltas', type=float, nargs='+', default=[1.0, 0.9, 0.8, 0.7, 0.5],
                        help='SSGA dynamic-stop thresholds to time (1.0: every stage runs)')
    parser.add_argument('--max-stages', type=int, help='SSGA: at most this many stages')
    parser.add_argument('--repeats', type=int, default=1,
                        help='runs per model, interleaved; figures are their medians')
    parser.add_argument('--threads', type=int, nargs='+',
                        help='torch thread counts to time one after the other (CPU)')
    parser.add_argument('--synthetic', metavar='HxW',
                        help='random frames of this input size instead of the test set')
    parser.add_argument('--breakdown', action='store_true',
                        help='SSGA: profile the parts of every stage')
    parser.add_argument('--plot', help='write a PNG of FPS and mean stages vs delta')
    parser.add_argument('--out-json', help='also write the figures to this json file')
    parser.add_argument('--device', default='cuda:0' if torch.cuda.is_available() else 'cpu')
    parser.add_argument('--cfg-options', nargs='+', action=DictAction,
                        help='override config settings, key=value')
    args = parser.parse_args(argv)
    if args.num_frames < 1 or args.warmup < 0 or args.repeats < 1:
        parser.error('--num-frames and --repeats must be >= 1 and --warmup >= 0')
    if args.threads and min(args.threads) < 1:
        parser.error('--threads must be >= 1')
    if args.synthetic:
        try:
            args.synthetic = tuple(int(v) for v in args.synthetic.lower().split('x'))
            assert len(args.synthetic) == 2 and min(args.synthetic) > 0
        except (ValueError, AssertionError):
            parser.error(f'--synthetic takes HxW, e.g. 600x1000, got {args.synthetic}')
    return args


def device_name(device: torch.device) -> str:
    """The accelerator's or the CPU's model name, as it should be quoted with a figure."""
    if device.type == 'cuda':
        return f'{torch.cuda.get_device_name(device)} (CUDA {torch.version.cuda})'
    name = platform.processor() or platform.machine()
    try:
        with open('/proc/cpuinfo') as f:
            for line in f:
                if line.startswith('model name'):
                    name = line.split(':', 1)[1].strip()
                    break
    except OSError:
        pass
    return f'{name} (CPU, {torch.get_num_threads()} torch threads)'


def load_frames(cfg, model, count: int, device: torch.device) -> List[dict]:
    """``count`` preprocessed test frames in video order, on ``device``."""
    dataset = DATASETS.build(cfg.test_dataloader.dataset)
    order = list(TrackImgSampler(dataset))
    if not order:
        raise RuntimeError('the test dataset has no frames')
    frames = []
    for idx in itertools.islice(itertools.cycle(order), count):
        with torch.no_grad():
            data = model.data_preprocessor(pseudo_collate([dataset[idx]]), False)
        frames.append(data)
    if len(order) < count:
        print(f'note: the test set has {len(order)} frames; its sequence is repeated to '
              f'reach {count} (every repeat starts the videos again)')
    return frames


def synthetic_frame(model, h: int, w: int, frame_id: int = 0,
                    generator: Optional[torch.Generator] = None) -> dict:
    """One random (H, W) uint8 frame of video 0 through the model's data preprocessor:
    ``inputs`` (1, 1, 3, H', W') and ``data_samples`` [TrackDataSample], as a test batch."""
    frame = DetDataSample(metainfo=dict(
        img_shape=(h, w), ori_shape=(h, w), scale_factor=(1.0, 1.0), frame_id=frame_id,
        video_id=0, img_id=frame_id, img_path=f'synthetic/{frame_id:06d}.png'))
    track = TrackDataSample()
    track.video_data_samples = [frame]
    image = torch.randint(0, 256, (1, 3, h, w), dtype=torch.uint8, generator=generator)
    with torch.no_grad():
        return model.data_preprocessor(dict(inputs=[image], data_samples=[track]), False)


def synthetic_frames(model, count: int, h: int, w: int) -> List[dict]:
    gen = torch.Generator().manual_seed(0)
    return [synthetic_frame(model, h, w, t, gen) for t in range(count)]


def stages_used(out, model) -> Optional[int]:
    """SSGA stages the last predicted frame ran: its ``metainfo['stages_used']`` (or, from
    models that still keep one, the last entry of the growing ``model.stages_used`` list,
    which is then cleared); None for a model that reports none."""
    meta = out[0][len(out[0]) - 1].metainfo
    if 'stages_used' in meta:
        return int(meta['stages_used'])
    kept = getattr(model, 'stages_used', None)
    if isinstance(kept, list) and kept:
        used = kept[-1]
        kept.clear()
        return used
    return None


@contextlib.contextmanager
def rpn_proposals(detector, count: Optional[int]):
    """The two-stage ``detector`` keeping ``count`` RPN proposals at test (its
    ``test_cfg.rpn.max_per_img``, as the RPN head reads it) inside the block."""
    if count is None:
        yield
        return
    cfgs = [c for c in (detector.test_cfg.get('rpn'), detector.rpn_head.test_cfg)
            if c is not None]
    old = [c.max_per_img for c in cfgs]
    try:
        for c in cfgs:
            c.max_per_img = count
        yield
    finally:
        for c, value in zip(cfgs, old):
            c.max_per_img = value


def matched_proposals(model) -> Optional[int]:
    """How many proposals the video model's base part keeps (two-stage adapters take the
    RPN's best ``num_objects``) when that is fewer than the base detector's own test_cfg
    keeps, else None (the base is then matched already)."""
    count = getattr(getattr(model, 'adapter', None), 'num_objects', None)
    rpn_cfg = getattr(model.detector, 'test_cfg', None)
    rpn_cfg = rpn_cfg.get('rpn') if rpn_cfg is not None else None
    if count is None or rpn_cfg is None or rpn_cfg.get('max_per_img', count) <= count:
        return None
    return count


def memory_per_frame(model, data: dict) -> Optional[Dict]:
    """Bytes of what an SSGA model's memory keeps for one frame (``ssga_head.remember`` on
    the base detector's output for ``data``) and how: levels (C, h, w), object embeddings
    (M, D), dtype."""
    head = getattr(model, 'ssga_head', None)
    if head is None or not hasattr(head, 'remember'):
        return None
    sample = data['data_samples'][0][0]
    with torch.no_grad():
        feats = model.adapter.extract_feat(data['inputs'][:, 0])
        objects = (model.adapter.frame_objects(feats, [sample])[0]
                   if head.reads_neighbour_boxes else None)
        kept = head.remember(feats, objects, model.adapter, 0)
    tensors = [t for t in (*kept.feats, kept.boxes_xyxy, kept.embeds) if t is not None]
    return dict(bytes=sum(t.numel() * t.element_size() for t in tensors),
                levels=[tuple(f.shape[1:]) for f in kept.feats],
                embeds=None if kept.embeds is None else tuple(kept.embeds.shape[1:]),
                dtype=str(tensors[0].dtype), frames=head.num_stages)


def parameter_counts(model) -> Dict[str, int]:
    """Parameters of the base detector and of what the video model adds to it."""
    base = sum(p.numel() for p in model.detector.parameters())
    return dict(base=base, added=sum(p.numel() for p in model.parameters()) - base)


def profile_parts(run: Callable[[dict], object], frames: List[dict], warmup: int,
                  device: torch.device) -> Dict[str, float]:
    """Run ``frames`` (the first ``warmup`` untimed) under torch.profiler; returns, in ms
    per profiled frame, the inclusive time of every labelled range: 'frame', 'head',
    'remember', and (stage, part) for each part of each stage. CPU time, or device time
    of the kernels launched inside a range on CUDA. Under ``(OPS, key)`` the same ranges'
    operators per frame: the aten ops the Python code dispatches (not those an op calls
    inside itself), each costing a few microseconds of CPU whatever its size, and on CUDA
    about one kernel launch each. Under ``(FLOPS, key)`` their floating-point operations
    per frame: what torch.profiler counts (convolutions, matrix products, elementwise
    multiply and add) and the attention's two products (``_sdpa_flops``); mmcv's RoIAlign,
    the gather and the box arithmetic count none, so a part's FLOPs per ms says how much of
    its time is arithmetic."""
    activities = [torch.profiler.ProfilerActivity.CPU]
    if device.type == 'cuda':
        activities.append(torch.profiler.ProfilerActivity.CUDA)
    with torch.no_grad():
        for data in frames[:warmup]:
            run(data)
        # with_flops also records the input shapes _sdpa_flops reads
        with torch.profiler.profile(activities=activities, with_flops=True) as prof:
            for data in frames[warmup:]:
                with torch.profiler.record_function(FRAME):
                    run(data)
                if device.type == 'cuda':
                    torch.cuda.synchronize(device)
    total = defaultdict(float)
    for event in prof.events():
        key = _range_key(event)
        if key is not None:
            us = (getattr(event, 'device_time_total', getattr(event, 'cuda_time_total', 0))
                  if device.type == 'cuda' else event.cpu_time_total)
            total[key] += us / 1e3
        elif event.name.startswith('aten::'):
            top = not _is_op(event.cpu_parent)
            flops = event.flops or (_sdpa_flops(event) if event.name == SDPA else 0)
            parent = event.cpu_parent
            while parent is not None and (top or flops):
                ranged = _range_key(parent)
                if ranged is not None:
                    total[(OPS, ranged)] += top
                    total[(FLOPS, ranged)] += flops
                parent = parent.cpu_parent
    count = len(frames) - warmup
    return {k: v / count for k, v in total.items()}


def _sdpa_flops(event) -> int:
    """Multiply-adds x 2 of scaled dot-product attention from its recorded input shapes,
    query (..., N, d), key (..., M, d), value (..., M, e): Q K^T and the weights times V."""
    query, key, value = event.input_shapes[:3]
    batch = 1
    for size in query[:-2]:
        batch *= size
    return 2 * batch * query[-2] * key[-2] * (query[-1] + value[-1])


def _is_op(event) -> bool:
    return event is not None and event.name.startswith('aten::')


def _range_key(event):
    """The ``profile_parts`` key of a labelled range: its label, or (stage, 'stage') for a
    stage and (stage, label) for a part inside one; None for anything else."""
    name = event.name
    if name.startswith(STAGE):
        return int(name[len(STAGE):]), 'stage'
    if name not in LABELS:
        return None
    parent = event.cpu_parent
    while parent is not None and not parent.name.startswith(STAGE):
        parent = parent.cpu_parent
    return name if parent is None else (int(parent.name[len(STAGE):]), name)


def print_breakdown(parts: Dict, base: Dict, num_stages: int, title: str,
                    name: str) -> Dict[str, object]:
    """A table of ``profile_parts`` figures: a row per part, a column per stage, the
    all-stage total in ms and in % of the ``base`` run's frame, the operators it dispatches
    per frame and its FLOPs per frame and per second (``profile_parts``): a part whose
    FLOPs per second are far below the base's spends its time on something else than
    arithmetic. Returns the table's ms per frame (all stages): ``base``, ``parts`` by
    label, ``head``, ``remember``, ``own`` (their sum) and ``frame``."""
    base_ms, base_ops = base[FRAME], base.get((OPS, FRAME), 0.0)
    base_flops = base.get((FLOPS, FRAME), 0.0)
    stages = [s for s in range(1, num_stages + 1) if (s, 'stage') in parts]
    pct = (lambda ms: f'{100 * ms / base_ms:.1f}%') if base_ms > 0 else (lambda ms: '-')
    print(f'\n{title}, torch.profiler, ms per frame and % of the profiled base '
          f'({base_ms:.2f} ms/frame, {base_ops:.0f} ops/frame, {base_flops / 1e6:.1f} '
          f'MFLOP/frame, {rate(base_flops, base_ms)} GFLOP/s) on {name}')
    print('| part | ' + ' | '.join(f'stage {s}' for s in stages) +
          ' | all stages | % of base | ops / frame | MFLOP / frame | GFLOP/s |')
    print('|---|' + '---|' * (len(stages) + 5))

    def summed(kind, key):  # over the stages
        return sum(parts.get((kind, (s, key)), 0.0) for s in stages)
    rows = [(label, [parts.get((s, key), 0.0) for s in stages], summed(OPS, key),
             summed(FLOPS, key)) for key, label in PARTS]
    stage_ms = [parts[(s, 'stage')] for s in stages]
    stage_ops, stage_flops = summed(OPS, 'stage'), summed(FLOPS, 'stage')
    rows.append(('other (in the stage, unlabelled)',
                 [t - sum(r[1][i] for r in rows) for i, t in enumerate(stage_ms)],
                 stage_ops - sum(r[2] for r in rows), stage_flops - sum(r[3] for r in rows)))
    rows.append(('stage total', stage_ms, stage_ops, stage_flops))
    for label, values, ops, flops in rows:
        print(f'| {label} | ' + ' | '.join(f'{v:.2f}' for v in values) +
              f' | {sum(values):.2f} | {pct(sum(values))} | {ops:.0f} | {flops / 1e6:.1f} '
              f'| {rate(flops, sum(values))} |')
    frame = parts[FRAME]
    ms = {FRAME: frame, HEAD: parts.get(HEAD, 0.0), REMEMBER: parts.get(REMEMBER, 0.0)}
    ops = {key: parts.get((OPS, key), 0.0) for key in ms}
    flops = {key: parts.get((FLOPS, key), 0.0) for key in ms}

    def own_and_rest(figures):  # head, remember, both, the frame without them, the frame
        head, remember, whole = figures[HEAD], figures[REMEMBER], figures[FRAME]
        return head, remember, head + remember, whole - head - remember, whole
    # SSGA's own work against the base, free of the run-to-run noise of the base's part,
    # which the rest repeats (several % on a loaded CPU, more than a stage costs at R-50)
    for label, t, n, f in zip(
            ('head (stages + stop)', 'remember (memory entry)',
             'SSGA\'s own work: head + remember',
             'rest: base detector, post-processing, memory', 'SSGA frame'),
            own_and_rest(ms), own_and_rest(ops), own_and_rest(flops)):
        print(f'| {label} | ' + ' | ' * len(stages) + f'{t:.2f} | {pct(t)} | {n:.0f} | '
              f'{f / 1e6:.1f} | {rate(f, t)} |')
    head, remember, own, _, whole = own_and_rest(ms)
    return dict(base=base_ms, parts={label: sum(values) for label, values, _, _ in rows},
                head=head, remember=remember, own=own, frame=whole)


def rate(flops: float, ms: float) -> str:
    """GFLOP/s of ``flops`` done in ``ms``, '-' where either is none."""
    return f'{flops / ms / 1e6:.1f}' if flops > 0 and ms > 0 else '-'


class Bench:
    """The runs of one benchmark: frames, the model, the runs to time and their results."""

    def __init__(self, args, detector: OnlineVideoDetector, frames: List[dict],
                 device: torch.device):
        self.args, self.detector, self.frames, self.device = args, detector, frames, device
        self.model = detector.model
        self.head = getattr(self.model, 'ssga_head', None)
        self.matched = matched_proposals(self.model)
        self.last_stages: List[int] = []

    def run_base(self, data):
        self.model.detector.predict(data['inputs'][:, 0],
                                    [track[0] for track in data['data_samples']])

    def run_model(self, data):
        out = self.model(data['inputs'], data['data_samples'], mode='predict')
        used = stages_used(out, self.model)
        if used is not None:
            self.last_stages.append(used)

    def measure(self) -> dict:
        """Each frame goes through every run in turn (the base, the matched base, the video
        model at each delta, each delta with its own memory), so that a machine that slows
        down slows them all alike; ``--repeats`` passes over the frames. Returns the median
        over passes of each run's mean seconds per frame, and the mean stages per delta."""
        deltas = self.args.deltas if self.head is not None else [None]
        keys = ['base'] + (['matched'] if self.matched is not None else []) + deltas
        sync = torch.cuda.synchronize if self.device.type == 'cuda' else (lambda *_: None)
        memory = getattr(self.model, 'memory', None)
        times, stages = defaultdict(list), {}
        try:
            for _ in range(self.args.repeats):
                memories = ({d: copy.deepcopy(memory) for d in deltas} if memory is not None
                            else {})
                for m in memories.values():
                    m.reset()
                total, used = defaultdict(float), defaultdict(list)
                with torch.no_grad():
                    for i, data in enumerate(self.frames):
                        for key in keys:
                            proposals = self.matched if key == 'matched' else None
                            if key in memories:
                                self.model.memory = memories[key]
                                if key is not None:
                                    self.head.delta = key
                            with rpn_proposals(self.model.detector, proposals):
                                sync(self.device)
                                start = time.perf_counter()
                                if key in ('base', 'matched'):
                                    self.run_base(data)
                                else:
                                    self.last_stages = used[key]
                                    self.run_model(data)
                                sync(self.device)
                            if i >= self.args.warmup:
                                total[key] += time.perf_counter() - start
                count = len(self.frames) - self.args.warmup
                for key in keys:
                    times[key].append(total[key] / count)
                    kept = used[key][self.args.warmup:]
                    stages[key] = sum(kept) / len(kept) if kept else None
        finally:
            if memory is not None:
                self.model.memory = memory
        return dict(times={k: statistics.median(v) for k, v in times.items()},
                    stages=stages, deltas=deltas)


def report(bench: Bench, result: dict, name: str) -> List[dict]:
    """Print one measurement (a thread count) and return its rows."""
    model, head = bench.model, bench.head
    base_name = type(model.detector).__name__
    method = 'SSGA' if head is not None else type(model).__name__
    times = result['times']
    base_s = times['base']
    matched_s = times.get('matched')
    proposals = model.detector.test_cfg.get('rpn', {}).get('max_per_img') \
        if hasattr(model.detector, 'test_cfg') and model.detector.test_cfg else None
    own = f' ({proposals} proposals, its test_cfg)' if proposals else ''
    print(f'base {base_name}: {1 / base_s:.2f} FPS ({1000 * base_s:.1f} ms/frame){own} '
          f'on {name}')
    if matched_s is not None:
        print(f'base {base_name} at {bench.matched} proposals (as many as {method}\'s base '
              f'part): {1 / matched_s:.2f} FPS ({1000 * matched_s:.1f} ms/frame) on {name}')
    rows = []
    for delta in result['deltas']:
        seconds = times[delta]
        mean_stages = result['stages'].get(delta)
        row = dict(delta=delta, stages=mean_stages, seconds=seconds, fps=1 / seconds,
                   latency_ratio=seconds / base_s,
                   matched_latency_ratio=None if matched_s is None else seconds / matched_s)
        rows.append(row)
        label = f'{method} delta={delta:g}' if delta is not None else method
        stage_text = ('' if mean_stages is None else
                      f'mean stages {mean_stages:.2f} of {head.test_stages}, ')
        matched = ('' if matched_s is None else
                   f', {seconds / matched_s:.3f}x the matched base')
        print(f'{label}: {1 / seconds:.2f} FPS ({1000 * seconds:.1f} ms/frame), {stage_text}'
              f'{method}/base FPS {base_s / seconds:.3f}, latency {seconds / base_s:.3f}x '
              f'the base{matched} on {name}')
    print()
    print('| model | delta | mean stages | ms/frame | FPS | latency / base | '
          'latency / matched base | device |')
    print('|---|---|---|---|---|---|---|---|')
    print(f'| base {base_name}{own} | - | 0 | {1000 * base_s:.1f} | {1 / base_s:.2f} | 1.000 | '
          f'{"-" if matched_s is None else f"{base_s / matched_s:.3f}"} | {name} |')
    if matched_s is not None:
        print(f'| base {base_name} ({bench.matched} proposals, matched) | - | 0 | '
              f'{1000 * matched_s:.1f} | {1 / matched_s:.2f} | {matched_s / base_s:.3f} | '
              f'1.000 | {name} |')
    for r in rows:
        stages = '-' if r['stages'] is None else f'{r["stages"]:.2f}'
        delta = '-' if r['delta'] is None else f'{r["delta"]:g}'
        matched = ('-' if r['matched_latency_ratio'] is None else
                   f'{r["matched_latency_ratio"]:.3f}')
        print(f'| {method} | {delta} | {stages} | {1000 * r["seconds"]:.1f} | {r["fps"]:.2f} '
              f'| {r["latency_ratio"]:.3f} | {matched} | {name} |')
    return rows


def breakdown(bench: Bench, name: str) -> List[dict]:
    """``--breakdown``: profile the base and each delta's SSGA run, print the parts; returns
    per delta ``print_breakdown``'s figures with the ``delta`` and the ``stages`` it ran."""
    args, model = bench.args, bench.model
    with rpn_proposals(model.detector, bench.matched):
        base = profile_parts(bench.run_base, bench.frames, args.warmup, bench.device)
    base_label = ('the matched base' if bench.matched is not None else 'the base')
    summaries = []
    for delta in args.deltas:
        bench.head.delta = delta
        model.memory.reset()
        bench.last_stages = []
        parts = profile_parts(bench.run_model, bench.frames, args.warmup, bench.device)
        used = bench.last_stages[args.warmup:]
        stages = sum(used) / len(used)
        figures = print_breakdown(parts, base, bench.head.num_stages,
                                  f'SSGA delta={delta:g} (mean stages {stages:.2f}), '
                                  f'parts against {base_label}', name)
        summaries.append(dict(figures, delta=delta, stages=stages))
    return summaries


def plot(path: str, rows: List[dict], base_fps: float, device: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    rows = sorted(rows, key=lambda r: r['delta'])
    deltas = [r['delta'] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(deltas, [r['fps'] for r in rows], 'o-', color='tab:blue', label='SSGA FPS')
    ax.axhline(base_fps, color='tab:gray', ls='--', label='base detector FPS')
    ax.set_xlabel('delta (dynamic-stop agreement threshold)')
    ax.set_ylabel('FPS (batch 1)', color='tab:blue')
    ax2 = ax.twinx()
    ax2.plot(deltas, [r['stages'] for r in rows], 's-', color='tab:red', label='mean stages')
    ax2.set_ylabel('mean stages used', color='tab:red')
    lines = ax.get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
    ax.legend(lines, [line.get_label() for line in lines], loc='best', fontsize=8)
    ax.set_title(f'SSGA online speed on {device}', fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    args = parse_args(argv)
    device = torch.device(args.device)
    detector = OnlineVideoDetector(args.config, args.checkpoint, str(device), args.cfg_options)
    model = detector.model
    head = getattr(model, 'ssga_head', None)
    if args.checkpoint is None and head is not None:
        print('warning: no checkpoint, random weights: untrained stages stop after one '
              'stage, so the stage counts below mean nothing')
    if args.max_stages is not None:
        if head is None:
            raise SystemExit(f'--max-stages: {type(model).__name__} has no SSGA head')
        head.max_stages = args.max_stages
        head.test_stages  # validates against the trained stages
    count = args.warmup + args.num_frames
    frames = (synthetic_frames(model, count, *args.synthetic) if args.synthetic else
              load_frames(detector.cfg, model, count, device))
    frames = [dict(data, inputs=data['inputs'].to(device)) for data in frames]
    shape = tuple(frames[0]['inputs'].shape[-2:])
    source = 'random synthetic frames' if args.synthetic else 'test-set frames'
    print(f'Online inference, batch 1, {args.num_frames} timed frames after {args.warmup} '
          f'warm-up frames ({source}), input {shape[0]}x{shape[1]}, data loading excluded'
          + (f', median of {args.repeats} interleaved runs' if args.repeats > 1 else ''))
    memory = memory_per_frame(model, frames[0])
    if memory is not None:
        kept = ([f'levels {memory["levels"]}'] if memory['levels'] else []) + (
            [f'object embeddings {memory["embeds"]}'] if memory['embeds'] else [])
        print(f'memory: {memory["bytes"] / 2**20:.2f} MB per stored frame ({memory["dtype"]} '
              f'{", ".join(kept)}), {memory["frames"]} frames kept: '
              f'{memory["frames"] * memory["bytes"] / 2**20:.1f} MB')

    bench = Bench(args, detector, frames, device)
    results = []
    for threads in (args.threads or [None]):
        if threads is not None:
            torch.set_num_threads(threads)
        name = device_name(device)
        print(f'device: {name}')
        measured = bench.measure()
        rows = report(bench, measured, name)
        times = measured['times']
        results.append(dict(device=name, threads=torch.get_num_threads(), rows=rows,
                            base_s=times['base'], matched_base_s=times.get('matched'),
                            matched_proposals=bench.matched))
        if args.breakdown:
            if head is None:
                print(f'--breakdown: {type(model).__name__} has no SSGA head to break down')
            else:
                results[-1]['breakdown'] = breakdown(bench, name)
        print()
    if args.out_json:
        with open(args.out_json, 'w') as f:
            json.dump(dict(device=results[-1]['device'], input_shape=shape,
                           num_frames=args.num_frames, warmup=args.warmup, repeats=args.repeats,
                           base_fps=1 / results[-1]['base_s'], rows=results[-1]['rows'],
                           memory=memory, params=parameter_counts(model),
                           adapter=type(getattr(model, 'adapter', None)).__name__,
                           runs=results),
                      f, indent=1)
    if args.plot and head is not None:
        plot(args.plot, results[-1]['rows'], 1 / results[-1]['base_s'], results[-1]['device'])
        print(f'plot written to {args.plot}')


if __name__ == '__main__':
    main()
