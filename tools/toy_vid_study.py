"""The ToyVID study: does SSGA beat its frozen base detector on datasets nobody tuned on, and
do the paper's ablations hold at small scale? One command, fixed seeds:

    python tools/toy_vid_study.py [--work-dir work_dirs/toy_study] [--data data/toy_vid]
        [--data-seeds 0 1 2] [--num-frames 20 [20 20]] [--train-seeds 0 [1 ...]]
        [--parts headline memory peers ablations detr detr_datasets] [--jobs 2]
    make study          # the headline and the memory on datasets 0, 1 and 2; peers and DINO
                        # on dataset 0
    make study-full     # every part (the ablations too) on dataset 0, the headline and
                        # DINO on 1 and 2
    make study-quick    # dataset 0, the headline only (base, +SSGA all stages / delta 0.9 /
                        # without past frames, the benchmark)

Dataset ``s`` is ToyVID generated with seed ``s`` (``--data`` for the first one, ``--data`` +
``_seed<s>`` for the others) and ``--num-frames`` frames a video (one length for all, or one
per data seed: the generator's 20 unless given); each has its own base training and SSGA
finetune, so the headline rows come with their spread over datasets; with ``--train-seeds``
each dataset's base and finetune are trained once more per further training seed
(``randomness.seed``, both trainings; 0 is the configs' own), headline only, in
``<dataset dir>/train_seed<k>/``, so that a dataset's rows also come with the spread its
training alone gives. The ablations, peers and the DETR-family base run on the first dataset
only (training seed 0), and the report says so. For each dataset the study

1. generates ToyVID unless its folder holds it;
2. trains the single-frame base detector once (step 1 of the two-step recipe);
3. finetunes SSGA on it with the base frozen (step 2) in every trained variant of the
   ablations: 1, 2, 3, 4 and 8 stages (descending order, matched RoIs), ascending and random
   order, glimpse RoIs, the stage's width (``VARIANTS``);
4. scores each with ``tools/test.py`` on the ToyVID val videos (``VIDMetric``: all, degraded
   and clean frames), the 4-stage model also at delta 0.9 / 0.8 / 0.7 / 0.5, at delta 0.9 with
   the paper's stop rule (embeddings), with 1..3 stages, and on the val frames cut into
   one-frame videos (no past frame at all); with part ``memory`` (and ``ablations``) also
   the model whose memory re-embeds every object's B_0 (variant ``memory_regressed``);
5. times base vs SSGA side by side with ``tools/analysis_tools/benchmark.py`` (every
   delta scored, and delta -1.0: the first stage only), and the ``memory_regressed`` model
   at every stage and at the first one;
6. (first dataset, part ``peers``) the peers (``PEER_RUNS``): finetunes SELSA (4 past
   frames) on the same base for as many iterations, scores it, the base and SSGA with online
   box rescoring, and times each side by side with its base;
7. (first dataset, part ``detr``) a DETR-family base: trains the toy DINO from the Faster
   R-CNN base's backbone, finetunes SSGA on it (base frozen) under ``DETR_FINETUNE_SEEDS``,
   scores the headline rows of each (and the DINO base through the same NMS as SSGA's
   detections: the seed-0 model with no stage) and times SSGA side by side with DINO;
   with part ``detr_datasets``, the same on every other dataset with the first finetune
   seed only;
8. writes ``<work-dir>/report.md`` with its tables and PNG plots (datasets after the first
   one live in ``<work-dir>/data_seed<s>/``).

Every step is a subprocess of the project's own tools, exactly as a user runs them, and is
skipped when its output exists (delete the work dir to start over). Training and scoring run
``--jobs`` at a time, one torch thread each unless fewer runs than workers can go at once (a
base alone, the one finetune of the headline on one dataset); the benchmark runs alone
afterwards. A training's float-level order, and with it the trained model, changes with its
thread count, so each dataset's ``training_threads.json`` keeps the count every training ran
with, and the report names them.
"""
import argparse
import contextlib
import json
import os
import os.path as osp
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

ROOT = osp.dirname(osp.dirname(osp.abspath(__file__)))
DEFAULT_NUM_FRAMES = 20  # make_toy_vid's own default (a test keeps them equal)
BASE_CFG = 'configs/toy/faster-rcnn_r18-tiny_fpn_1xb8-4e_toyvid.py'
# The base trains with mmdet's RoI extractor computed by the plugin's gather (same features
# and gradients, its training about 1.6x faster on the CPU); it is scored and timed as its
# config says, with mmcv's RoIAlign.
BASE_TRAIN_OPTIONS = ['model.roi_head.bbox_roi_extractor.type=GatherRoIExtractor']
TRAINING_THREADS = 'training_threads.json'  # per dataset: training name -> torch threads
SSGA_CFG = 'configs/ssga/ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py'
# the same model reading its local features as RoIs of the neighbour's feature maps
ROIS_CFG = 'configs/ssga/ssga-rois_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py'
# glimpse scale of stage i when a model has l stages: farthest frame (stage 1) widest
GLIMPSE_SCALES = {1: [3.0], 2: [3.0, 2.0], 3: [3.0, 2.0, 1.5], 4: [3.0, 2.0, 1.5, 1.0],
                  8: [3.0, 2.5, 2.0, 1.75, 1.5, 1.25, 1.0, 1.0]}
# stage i's foreground IoU threshold when a model has l stages: rising as the shipped
# config's (0.5, 0.6, 0.7, 0.7)
STAGE_IOU_THRS = {1: [0.5], 2: [0.5, 0.6], 3: [0.5, 0.6, 0.7], 4: [0.5, 0.6, 0.7, 0.7],
                  8: [0.5, 0.55, 0.6, 0.65, 0.7, 0.7, 0.7, 0.7]}


def stages_options(num: int) -> list:
    return [f'model.ssga_head.num_stages={num}',
            f'model.ssga_head.glimpse_scales={GLIMPSE_SCALES[num]}'.replace(' ', ''),
            f'model.adapter.stage_iou_thrs={STAGE_IOU_THRS[num]}'.replace(' ', ''),
            f'train_dataloader.dataset.pipeline.0.num_ref_frames={num}',
            f'train_dataloader.dataset.pipeline.0.frame_range={max(8, num)}']


def order_options(order: str) -> list:
    return [f'model.stage_order={order}', f'train_dataloader.dataset.pipeline.0.order={order}']


# trained SSGA variants: name -> (what differs from the shipped config, cfg-options[, the
# config they apply to when not SSGA_CFG])
VARIANTS = {
    'ssga4': ('4 stages, descending, the matched neighbour boxes\' embeddings kept from when '
              'the neighbour was current, read where the base scored the match at least as '
              'high as the current object (the shipped config)', []),
    'ssga1': ('1 stage', stages_options(1)),
    'ssga2': ('2 stages', stages_options(2)),
    'ssga3': ('3 stages', stages_options(3)),
    'ssga8': ('8 stages', stages_options(8)),
    'asc': ('ascending order', order_options('ascending')),
    'random': ('random order', order_options('random')),
    'matched_rois': ('the matched boxes as RoIs of the neighbour\'s feature maps, embedded by '
                     'the base box head in every stage (the enlarged current box where none '
                     'matches)', [], ROIS_CFG),
    'glimpse': ('glimpse RoIs (the enlarged current box, the paper\'s), base box head',
                ['model.ssga_head.roi_source=glimpse',
                 'model.ssga_head.confident_matches_only=False'], ROIS_CFG),
    'ungated_match': ('every matched neighbour box read, whatever the base scored it',
                      ['model.ssga_head.confident_matches_only=False']),
    'rois_labels': ('stage labels from the proposals', ['model.adapter.stage_targets=rois']),
    'memory_regressed': ('the memory of every object\'s B_0 re-embedded, not the proposals '
                         'and the best objects\' B_0',
                         ['model.adapter.memory_boxes=regressed',
                          'model.adapter.reembed_objects=None']),
    'roi_conv': ('local features by a grouped conv of a 5 x 5 matched RoI of one sample per bin '
                 '(REGO\'s)',
                 ['model.ssga_head.local_features=roi_conv',
                  'model.ssga_head.roi_extractor.roi_layer.output_size=5',
                  'model.ssga_head.roi_extractor.roi_layer.sampling_ratio=1'], ROIS_CFG),
    'wide_stage': ('the paper\'s stage: 256-d, sigma on the combined embedding, MLP N_box, '
                   'grouped conv of a 7 x 7 matched RoI of 2 x 2 samples',
                   ['model.ssga_head.hidden_dims=256', 'model.ssga_head.sigma_in_hidden=False',
                    'model.ssga_head.linear_reg=False', 'model.ssga_head.local_features=roi_conv',
                    'model.ssga_head.roi_extractor.roi_layer.output_size=7',
                    'model.ssga_head.roi_extractor.roi_layer.sampling_ratio=2'], ROIS_CFG),
    'narrow_stage': ('the shipped stage aggregating in 64-d instead of 128 (less than half '
                     'its FLOPs)', ['model.ssga_head.hidden_dims=64']),
}


def variant_config(name: str) -> str:
    """The config a trained variant's cfg-options apply to."""
    return VARIANTS[name][2] if len(VARIANTS[name]) > 2 else SSGA_CFG
DELTAS = (0.9, 0.8, 0.7, 0.5)
TEST_CFG = 'model.ssga_head.test_cfg'  # the one home of delta, max_stages, stop_on, ...


PARTS = ('headline', 'memory', 'peers', 'ablations', 'detr', 'detr_datasets')
# the headline rows, scored on every dataset: the base, +SSGA with every stage, at the
# default delta, and without any past frame; and +SSGA scored with the paper's temperature 1
HEADLINE = (('base', 'base', [], 'val'), ('ssga4_all', 'ssga4', [f'{TEST_CFG}.delta=1.0'], 'val'),
            ('ssga4_d0.9', 'ssga4', [f'{TEST_CFG}.delta=0.9'], 'val'),
            ('ssga4_single', 'ssga4', [f'{TEST_CFG}.delta=1.0'], 'single'),
            ('ssga4_t1', 'ssga4', [f'{TEST_CFG}.delta=1.0', f'{TEST_CFG}.temperature=1.0'],
             'val'))


# part 'memory', on every dataset: the shipped memory against re-embedding every B_0
MEMORY_RUNS = (('memory_regressed_all', 'memory_regressed', [f'{TEST_CFG}.delta=1.0'], 'val'),)


def evaluations(parts=PARTS) -> list:
    """(run name, variant or 'base', test cfg-options, val json) of every scoring."""
    if 'ablations' not in parts:
        return list(HEADLINE) + list(MEMORY_RUNS) * ('memory' in parts)
    runs = [('base', 'base', [], 'val')]
    for name in VARIANTS:
        runs.append((f'{name}_all', name, [f'{TEST_CFG}.delta=1.0'], 'val'))
    for name in ('ssga4', 'asc', 'random'):
        runs.append((f'{name}_d0.9', name, [f'{TEST_CFG}.delta=0.9'], 'val'))
    for delta in DELTAS[1:]:
        runs.append((f'ssga4_d{delta}', 'ssga4', [f'{TEST_CFG}.delta={delta}'], 'val'))
    for rule in ('predictions', 'embeds'):
        runs.append((f'ssga4_d0.9_{rule}', 'ssga4', [f'{TEST_CFG}.delta=0.9',
                                                     f'{TEST_CFG}.stop_on={rule}'], 'val'))
    for k in (1, 2, 3):
        runs.append((f'ssga4_max{k}', 'ssga4',
                     [f'{TEST_CFG}.delta=1.0', f'{TEST_CFG}.max_stages={k}'], 'val'))
    runs.append(('ssga4_single', 'ssga4', [f'{TEST_CFG}.delta=1.0'], 'single'))
    return runs


class Study:
    """One dataset's runs: ToyVID of ``data_seed`` in ``data``, outputs in ``out``."""

    def __init__(self, out: str, data: str, data_seed: int, parts=PARTS, base_threads=1,
                 variant_threads=1, detr_seeds=None, num_frames: int = DEFAULT_NUM_FRAMES,
                 train_seed: int = 0):
        self.out = osp.abspath(out)
        self.num_frames = num_frames  # of each generated video
        self.train_seed = train_seed  # of its base and every finetune; 0: the configs' own
        self.seed_options = [f'randomness.seed={train_seed}'] if train_seed else []
        self.base_threads = base_threads  # a base alone in the pool may use every worker's core
        # so may the finetune of a study that trains one model only (the headline on one
        # dataset), and its scorings then run side by side
        self.variant_threads = variant_threads
        self.data = osp.abspath(data)
        self.data_seed = data_seed
        self.parts = tuple(parts)
        self.detr_seeds = tuple(detr_seeds or DETR_FINETUNE_SEEDS)  # SSGA-on-DINO finetunes
        self.py = sys.executable
        os.makedirs(self.out, exist_ok=True)
        self.log = open(osp.join(self.out, 'study.log'), 'a')
        self.timings = {}
        self.skipped = []  # steps whose output existed: then the wall time is not the study's
        self.started = time.time()  # a step this invocation ran is not reused when asked again
        self.base_lock = threading.Lock()  # one training of the base, whoever asks first
        # across invocations: a reused training keeps the thread count it ran with
        self.threads_path = osp.join(self.out, TRAINING_THREADS)
        self.training_threads = (json.load(open(self.threads_path))
                                 if osp.exists(self.threads_path) else {})
        self.asked_trainings = []  # trained or reused by this invocation
        self.record_lock = threading.Lock()

    # ------------------------------------------------------------ running the tools
    def run(self, name: str, cmd: list, threads: int) -> None:
        env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
        start = time.time()
        self.say(f'start {name}')
        with open(osp.join(self.out, f'{name}.stdout'), 'w') as f:
            proc = subprocess.run(cmd, cwd=ROOT, env=env, stdout=f, stderr=subprocess.STDOUT)
        self.timings[name] = time.time() - start
        if proc.returncode:
            raise RuntimeError(f'{name} failed (exit {proc.returncode}); see '
                               f'{osp.join(self.out, name + ".stdout")}')
        self.say(f'done  {name} in {self.timings[name]:.0f} s')

    def reused(self, step: str, output: str) -> None:
        # once per step: every chain of a dataset asks for its base again
        if osp.getmtime(output) < self.started and step not in self.skipped:
            self.skipped.append(step)

    def say(self, text: str) -> None:
        line = f'[{time.strftime("%H:%M:%S")}] {text}'
        print(line, flush=True)
        self.log.write(line + '\n')
        self.log.flush()

    def data_options(self, val: str = 'val') -> list:
        ann = f'{self.data}/annotations/toy_vid_{val}.json'
        root = f'{self.data}/'
        return [f'train_dataloader.dataset.data_root={root}',
                f'val_dataloader.dataset.data_root={root}',
                f'test_dataloader.dataset.data_root={root}',
                f'test_dataloader.dataset.ann_file={ann}',
                f'val_evaluator.ann_file={ann}', f'test_evaluator.ann_file={ann}']

    def checkpoint(self, variant: str) -> str:
        path = osp.join(self.out, variant, 'last_checkpoint')
        return open(path).read().strip() if osp.exists(path) else ''

    def train(self, variant: str, threads: int = 1) -> None:
        """Train ``variant`` (after its dataset's base, which the variants share) with
        ``threads`` torch threads; the base always with ``base_threads``."""
        if variant != 'base':
            self.train('base')
        with self.base_lock if variant == 'base' else contextlib.nullcontext():
            self._train(variant, self.base_threads if variant == 'base' else
                        max(threads, self.variant_threads))

    def _train(self, variant: str, threads: int) -> None:
        if variant == 'base':
            self.train_config('base', BASE_CFG, BASE_TRAIN_OPTIONS + self.seed_options, threads)
        else:
            self.train_config(variant, variant_config(variant), VARIANTS[variant][1] + [
                f'load_from={self.checkpoint("base")}'] + self.seed_options, threads)

    def test(self, run: str, variant: str, options: list, val: str, threads: int) -> None:
        if variant == 'base':
            self.score(run, BASE_CFG, 'base', options, val, threads)
        else:
            self.score(run, variant_config(variant), variant, VARIANTS[variant][1] + options,
                       val, threads)

    def train_config(self, name: str, cfg: str, options: list, threads: int) -> None:
        """``tools/train.py cfg`` into ``<out>/<name>`` on this dataset (no validation),
        unless that directory already holds a checkpoint."""
        with self.record_lock:
            if name not in self.asked_trainings:
                self.asked_trainings.append(name)
        if self.checkpoint(name):
            self.reused(f'train_{name}', osp.join(self.out, name, 'last_checkpoint'))
            return
        no_val = ['val_cfg=None', 'val_dataloader=None', 'val_evaluator=None']
        self.run(f'train_{name}', [self.py, 'tools/train.py', cfg, '--work-dir',
                                   osp.join(self.out, name), '--cfg-options',
                                   *self.data_options(), *no_val, *options], threads)
        with self.record_lock:
            self.training_threads[name] = threads
            with open(self.threads_path, 'w') as f:
                json.dump(self.training_threads, f, indent=1)

    def score(self, run: str, cfg: str, model: str, options: list, val: str,
              threads: int) -> None:
        """``tools/test.py cfg`` on the trained ``model``'s checkpoint over the ``val`` json,
        into ``<out>/test/<run>``, unless its leaderboard exists."""
        work = osp.join(self.out, 'test', run)
        if osp.exists(osp.join(work, 'test.leaderboard.json')):
            self.reused(f'test_{run}', osp.join(work, 'test.leaderboard.json'))
            return
        self.run(f'test_{run}', [self.py, 'tools/test.py', cfg, self.checkpoint(model),
                                 '--work-dir', work, '--cfg-options', *self.data_options(val),
                                 *options, f'test_evaluator.outfile_prefix={work}/test'],
                 threads)

    def benchmark(self, name: str, cfg: str, model: str, deltas: list,
                  options: list = ()) -> None:
        """``benchmark.py cfg`` on the trained ``model``'s checkpoint, side by side with its
        base (200 val frames, alone, 1 thread), into ``<out>/<name>.json`` unless it exists.
        Each figure is the median of 3 interleaved passes over the frames: one pass moved the
        first stage's ratio by about +-0.006 from run to run, as much as a target's margin."""
        out = osp.join(self.out, f'{name}.json')
        if osp.exists(out):
            self.skipped.append(name)
            return
        self.run(name, [self.py, 'tools/analysis_tools/benchmark.py', cfg, self.checkpoint(model),
                        '--num-frames', '200', '--repeats', '3', '--deltas', *deltas,
                        '--out-json', out,
                        '--cfg-options', *self.data_options(), *options], threads=1)

    # ------------------------------------------------------------ the study
    def prepare_data(self) -> None:
        val = f'{self.data}/annotations/toy_vid_val.json'
        if not osp.exists(val):
            self.run('make_toy_vid', [self.py, 'tools/dataset_converters/make_toy_vid.py',
                                      self.data, '--seed', str(self.data_seed),
                                      '--num-frames', str(self.num_frames)], 2)
        with open(val) as f:
            made = json.load(f).get('info', {})
        if made.get('seed') != self.data_seed:
            seed = ('no seed (made before ToyVID recorded it)' if 'seed' not in made
                    else f'seed {made["seed"]}')
            raise ValueError(f'{val}: ToyVID of {seed}, the study asks for data seed '
                             f'{self.data_seed}; give another --data (or delete the folder to '
                             f'generate it)')
        if made.get('num_frames') != self.num_frames:
            raise ValueError(f'{val}: ToyVID of {made.get("num_frames")} frames a video, the '
                             f'study asks for {self.num_frames} (--num-frames); give another '
                             f'--data (or delete the folder to generate it)')
        single = f'{self.data}/annotations/toy_vid_single.json'
        if not osp.exists(single):
            write_single_frame_videos(val, single)

    def jobs(self) -> list:
        """Independent chains of steps (callables), longest first, so that the workers of a
        pool finish together; each trains what it scores (its base first)."""
        by_variant = {}
        for run in evaluations(self.parts):
            by_variant.setdefault(run[1], []).append(run)

        def variant_job(variant):
            self.train(variant)
            with ThreadPoolExecutor(self.variant_threads) as scorings:
                for future in [scorings.submit(self.test, *run, threads=1)
                               for run in by_variant[variant]]:
                    future.result()

        longest = ['ssga8', 'ssga4', 'wide_stage', 'roi_conv', 'glimpse']  # then the rest
        order = longest + [v for v in by_variant if v not in longest and v != 'base'] + ['base']
        chains = [lambda v=v: variant_job(v) for v in order if v in by_variant]
        if 'peers' in self.parts:
            chains.insert(0, lambda: peers_job(self))  # three SELSA trainings: the longest
        if 'detr' in self.parts:
            chains.insert(0, lambda: detr_job(self))  # a DINO training, then three finetunes
        return chains

    def after_jobs(self) -> None:
        """What needs every training done: the benchmarks, alone (two at a time would
        disturb each other's timings)."""
        if 'peers' in self.parts:
            peers_after_ssga(self)
        if 'detr' in self.parts:
            detr_benchmark(self)
        if 'memory' in self.parts or 'ablations' in self.parts:
            memory_benchmark(self)
        self.benchmark('benchmark', SSGA_CFG, 'ssga4', ['1.0', *map(str, DELTAS), '-1.0'])


def check_work_dir(work_dir: str, first_seed: int, num_frames: dict = None) -> None:
    """Refuse a work dir whose first dataset's runs (its top level) are of another seed, or
    whose runs of an asked seed (``num_frames``: seed -> frames a video) are of another video
    length: the study would reuse them as this dataset's."""
    path = osp.join(work_dir, 'study.json')
    if not osp.exists(path):
        return
    with open(path) as f:
        meta = json.load(f)
    seeds = meta.get('data_seeds') or [0]
    if seeds[0] != first_seed:
        raise ValueError(f'{work_dir} holds the runs of data seed {seeds[0]} (study.json); '
                         f'data seed {first_seed} first needs another --work-dir')
    ran = {str(seed): n for seed, n in (meta.get('num_frames') or {}).items()}
    for seed, frames in (num_frames or {}).items():
        # a study that recorded no length ran the generator's default
        before = ran.get(str(seed), DEFAULT_NUM_FRAMES) if str(seed) in map(str, seeds) else None
        if before is not None and before != frames:
            raise ValueError(f'{work_dir} holds the runs of data seed {seed} on videos of '
                             f'{before} frames (study.json); {frames} frames need another '
                             f'--work-dir')


def main(args) -> None:
    start = time.time()
    first, *others = args.data_seeds
    detr_everywhere = 'detr_datasets' in args.parts
    # a base (and a headline finetune) per dataset and further training seed
    replicas = len(args.data_seeds) * (len(args.train_seeds) - 1)
    # every variant waits for its dataset's base: with fewer bases than workers they would
    # train one thread each beside idle cores
    base_threads = max(1, args.jobs // (len(args.data_seeds) + replicas))
    trainings = (len({run[1] for run in evaluations(args.parts)} - {'base'})
                 * len(args.data_seeds) + ('peers' in args.parts) + ('detr' in args.parts)
                 + detr_everywhere * len(others) + replicas)
    variant_threads = max(1, args.jobs // trainings)
    frames = dict(zip(args.data_seeds, args.num_frames))
    studies = [Study(args.work_dir, args.data, first, args.parts, base_threads,
                     variant_threads, num_frames=frames[first])] + [
        Study(osp.join(args.work_dir, f'data_seed{seed}'), f'{args.data}_seed{seed}', seed,
              ['headline'] + ['memory'] * ('memory' in args.parts) + ['detr'] * detr_everywhere,
              base_threads, variant_threads,
              detr_seeds=DETR_FINETUNE_SEEDS[:1], num_frames=frames[seed]) for seed in others]
    datasets = list(studies)  # training seed 0: every part asked
    for k in args.train_seeds[1:]:
        studies += [Study(osp.join(st.out, f'train_seed{k}'), st.data, st.data_seed,
                          ['headline'], base_threads, variant_threads,
                          num_frames=st.num_frames, train_seed=k) for st in datasets]
    check_work_dir(args.work_dir, first, frames)
    for study in studies:
        study.prepare_data()
    with ThreadPoolExecutor(args.jobs) as pool:
        # every dataset's base first: each chain starts by waiting for its own base, and a
        # worker held by a chain that waits leaves its core idle
        futures = [pool.submit(study.train, 'base') for study in studies]
        futures += [pool.submit(job) for study in studies for job in study.jobs()]
        for future in futures:
            future.result()
    main_study = studies[0]
    main_study.after_jobs()  # timings: the first dataset's models only
    minutes = (time.time() - start) / 60
    main_study.say(f'study finished in {minutes:.1f} min')
    with open(osp.join(main_study.out, 'benchmark.json')) as f:
        device = json.load(f)['device']  # what the models ran on (GPU or CPU)

    def step_name(st: Study, step: str) -> str:  # another dataset's steps by its folder
        return step if st is main_study else f'{osp.relpath(st.out, main_study.out)}/{step}'

    def step_key(st: Study, step: str) -> str:  # by data seed (and training seed)
        seed = f'train_seed{st.train_seed}/' if st.train_seed else ''
        return f'seed{st.data_seed}/{seed}{step}'

    with open(osp.join(main_study.out, 'study.json'), 'w') as f:
        json.dump(dict(device=f'{device}; {os.cpu_count()} CPU cores', minutes=minutes,
                       skipped_steps=[step_name(st, s) for st in studies for s in st.skipped],
                       # None: trained before the study recorded thread counts
                       training_threads={step_name(st, n): st.training_threads.get(n)
                                         for st in studies for n in st.asked_trainings},
                       command=' '.join(['python'] + sys.argv), ssga_config=SSGA_CFG,
                       base_config=BASE_CFG, selsa_config=SELSA_CFG,
                       detr_base_config=DETR_BASE_CFG, detr_ssga_config=DETR_SSGA_CFG,
                       detr_finetune_seeds=list(DETR_FINETUNE_SEEDS), parts=list(args.parts),
                       detr_datasets=[str(st.data_seed) for st in studies
                                      if 'detr' in st.parts],
                       data_seeds=list(args.data_seeds),
                       num_frames={str(st.data_seed): st.num_frames for st in studies},
                       datasets={str(st.data_seed): osp.relpath(st.out, main_study.out)
                                 for st in datasets},
                       train_seeds=list(args.train_seeds),
                       # data seed -> further training seed -> its runs' folder
                       train_seed_dirs={str(d.data_seed): {
                           str(st.train_seed): osp.relpath(st.out, main_study.out)
                           for st in studies if st.train_seed and st.data_seed == d.data_seed}
                           for d in datasets if len(args.train_seeds) > 1},
                       variants={k: dict(what=v[0], cfg_options=v[1],
                                         config=variant_config(k))
                                 for k, v in VARIANTS.items()},
                       seconds_per_step={step_key(st, n): t for st in studies
                                         for n, t in st.timings.items()}), f, indent=1)
    main_study.run('report', [main_study.py, 'tools/analysis_tools/toy_vid_report.py',
                              main_study.out], 1)
    print(open(osp.join(main_study.out, 'report.md')).read())


def write_single_frame_videos(src: str, dst: str) -> None:
    """The val set with every frame its own one-frame video: the model sees no past frame
    (its stages get copies of the current frame), which isolates what the neighbours add."""
    with open(src) as f:
        data = json.load(f)
    data['videos'] = [dict(id=img['id'], name=f'single_{img["id"]}') for img in data['images']]
    for img in data['images']:
        img['video_id'], img['frame_id'] = img['id'], 0
    with open(dst, 'w') as f:
        json.dump(data, f)


# ------------------------------------------------------------ peers: SELSA, box rescoring
SELSA_CFG = 'configs/selsa/selsa_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py'
RESCORED_BASE_CFG = 'configs/rescoring/online-rescoring_faster-rcnn_r18-tiny_fpn_toyvid.py'
RESCORED_SSGA_CFG = ('configs/rescoring/'
                     'ssga-online-rescoring_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py')
# SELSA's two design choices, measured: the paper's cosine similarity instead of
# mmtracking's scaled dot product, and an aggregator that starts adding nothing
COSINE = ['model.selsa_head.aggregator.similarity=cosine']
ZERO_INIT = ['model.selsa_head.aggregator.zero_init_output=True']
# trained peers -> (config, cfg-options): finetuned from the study's base checkpoint for as
# many iterations as SSGA (the SELSA config inherits SSGA's schedule)
PEER_TRAININGS = {'selsa4': (SELSA_CFG, []), 'selsa4_cosine': (SELSA_CFG, COSINE),
                  'selsa4_zero_init': (SELSA_CFG, ZERO_INIT)}
# scored peer runs -> (config, the trained model whose checkpoint it scores, test
# cfg-options, val json); the base and +SSGA rows are the study's own runs
PEER_RUNS = {
    'base_rescored': (RESCORED_BASE_CFG, 'base', [], 'val'),
    'selsa4': (SELSA_CFG, 'selsa4', [], 'val'),
    'selsa4_single': (SELSA_CFG, 'selsa4', [], 'single'),
    'selsa4_cosine': (SELSA_CFG, 'selsa4_cosine', COSINE, 'val'),
    'selsa4_zero_init': (SELSA_CFG, 'selsa4_zero_init', ZERO_INIT, 'val'),
    'ssga4_rescored': (RESCORED_SSGA_CFG, 'ssga4', ['model.ssga_head.test_cfg.delta=1.0'],
                       'val'),
}
# timed side by side with their base detector, each into benchmark_<run>.json
PEER_BENCHMARKS = ('base_rescored', 'selsa4', 'ssga4_rescored')


def train_peer(study: 'Study', name: str, threads: int) -> None:
    cfg, options = PEER_TRAININGS[name]
    study.train_config(name, cfg, options + [f'load_from={study.checkpoint("base")}'], threads)


def test_peer(study: 'Study', run: str, threads: int) -> None:
    cfg, model, options, val = PEER_RUNS[run]
    study.score(run, cfg, model, options, val, threads)


def benchmark_peer(study: 'Study', run: str) -> None:
    cfg, model, options, _ = PEER_RUNS[run]
    study.benchmark(f'benchmark_{run}', cfg, model, ['1.0'], options)


def peers_job(study: 'Study') -> None:
    """The peers that need no SSGA checkpoint: train the SELSA variants, score them and the
    rescored base (the rescored SSGA waits for SSGA: ``peers_after_ssga``)."""
    study.train('base')
    for name in PEER_TRAININGS:
        train_peer(study, name, threads=1)
    for run, (_, model, _, _) in PEER_RUNS.items():
        if model in PEER_TRAININGS or model == 'base':
            test_peer(study, run, threads=1)


def peers_after_ssga(study: 'Study') -> None:
    """The remaining peer scorings, then every peer benchmark (alone, as SSGA's)."""
    for run in PEER_RUNS:
        test_peer(study, run, threads=1)
    for run in PEER_BENCHMARKS:
        benchmark_peer(study, run)


# ------------------------------------------------------------ a DETR-family base: DINO
DETR_BASE_CFG = 'configs/toy/dino-3scale_r18-tiny_1xb8-8e_toyvid.py'
DETR_SSGA_CFG = 'configs/ssga/ssga_dino-3scale_r18-tiny_1xb4-300iter_toyvid.py'
# DINO trains over twice as long as the toy Faster R-CNN: one dataset (the first), and
# the spread from SSGA finetuned on it under three training seeds
DETR_FINETUNE_SEEDS = (0, 1, 2)


def detr_runs(seeds=DETR_FINETUNE_SEEDS) -> list:
    """(run name, trained model, test cfg-options, val json) of the DETR part's scorings.
    ``dino_base_nms``: the first SSGA model with no stage, i.e. the DINO base through the
    NMS its one-to-many stages need, the like-for-like base."""
    runs = [('dino_base', 'dino_base', [], 'val'),
            ('dino_base_nms', f'dino_ssga4_seed{seeds[0]}', [f'{TEST_CFG}.max_stages=0'],
             'val')]
    for seed in seeds:
        model = f'dino_ssga4_seed{seed}'
        runs += [(f'{model}_all', model, [f'{TEST_CFG}.delta=1.0'], 'val'),
                 (f'{model}_d0.9', model, [f'{TEST_CFG}.delta=0.9'], 'val'),
                 (f'{model}_single', model, [f'{TEST_CFG}.delta=1.0'], 'single')]
    return runs


def detr_job(study: 'Study') -> None:
    """DINO on the backbone of the dataset's Faster R-CNN base, then SSGA on the frozen DINO
    once per finetune seed (``study.detr_seeds``), each scored as the headline scores the
    Faster R-CNN."""
    study.train('base')
    study.train_config('dino_base', DETR_BASE_CFG, [
        f'model.backbone.init_cfg.checkpoint={study.checkpoint("base")}'], study.base_threads)
    for seed in study.detr_seeds:
        study.train_config(f'dino_ssga4_seed{seed}', DETR_SSGA_CFG, [
            f'randomness.seed={seed}', f'load_from={study.checkpoint("dino_base")}'], 1)
    for run, model, options, val in detr_runs(study.detr_seeds):
        cfg = DETR_BASE_CFG if model == 'dino_base' else DETR_SSGA_CFG
        study.score(run, cfg, model, options, val, 1)


def memory_benchmark(study: 'Study') -> None:
    """The model with every B_0 re-embedded, timed as the shipped one, at every stage and at
    the first one: what the shipped memory saves per frame."""
    study.benchmark('benchmark_memory_regressed', SSGA_CFG, 'memory_regressed', ['1.0', '-1.0'],
                    VARIANTS['memory_regressed'][1])


def detr_benchmark(study: 'Study') -> None:
    """SSGA on DINO (the first finetune seed's model) side by side with the DINO base."""
    study.benchmark('benchmark_dino', DETR_SSGA_CFG, f'dino_ssga4_seed{DETR_FINETUNE_SEEDS[0]}',
                    ['1.0', '0.9', '-1.0'])


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--work-dir', default='work_dirs/toy_study')
    parser.add_argument('--data', default='data/toy_vid', help='ToyVID root (generated if '
                        'missing)')
    parser.add_argument('--data-seeds', type=int, nargs='+', default=[0, 1, 2],
                        help='ToyVID seeds: every part on the first, the headline on all')
    parser.add_argument('--num-frames', type=int, nargs='+', default=[DEFAULT_NUM_FRAMES],
                        help='frames a video of the generated datasets: one length for all, '
                        'or one per data seed')
    parser.add_argument('--train-seeds', type=int, nargs='+', default=[0],
                        help='training seeds of every dataset\'s base and finetune (0, the '
                        'configs\' own, first): each further one trains and scores the '
                        'headline once more')
    parser.add_argument('--parts', nargs='+', choices=PARTS, default=list(PARTS),
                        help='what runs on the first dataset (the headline always does; '
                        'detr_datasets: DINO on every dataset)')
    parser.add_argument('--jobs', type=int, default=2, help='runs at a time (1 thread each)')
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error('--jobs must be >= 1')
    if len(set(args.data_seeds)) != len(args.data_seeds):
        parser.error(f'--data-seeds repeats a seed: {args.data_seeds}')
    if len(args.num_frames) == 1:
        args.num_frames = args.num_frames * len(args.data_seeds)
    if len(args.num_frames) != len(args.data_seeds):
        parser.error(f'--num-frames gives {len(args.num_frames)} lengths for '
                     f'{len(args.data_seeds)} data seeds: one for all, or one per seed')
    if min(args.num_frames) < 1:
        parser.error(f'--num-frames must be >= 1, got {args.num_frames}')
    if args.train_seeds[0] != 0 or len(set(args.train_seeds)) != len(args.train_seeds):
        parser.error(f'--train-seeds must start with 0 (the configs\' own seed, every part\'s '
                     f'runs) and repeat none, got {args.train_seeds}')
    # DINO on every dataset is DINO on the first one too
    args.parts = tuple(p for p in PARTS if p in args.parts or p == 'headline'
                       or (p == 'detr' and 'detr_datasets' in args.parts))
    return args


if __name__ == '__main__':
    main(parse_args())
