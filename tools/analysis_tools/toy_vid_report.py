"""The report of a ToyVID study (``tools/toy_vid_study.py``): tables and plots from the runs'
own outputs, so it can be rewritten without rerunning anything:

    python tools/analysis_tools/toy_vid_report.py work_dirs/toy_study

Reads ``test/<run>/test.leaderboard.json`` (``VIDMetric``), ``test/<run>/stages_used_test.json``
(``DynamicStopHook``) and ``benchmark.json`` (``benchmark.py --out-json``); writes
``report.md`` and its PNGs beside them. Figures are percent.
"""
import argparse
import json
import os.path as osp
from typing import Dict, Optional

METRICS = (('bbox_mAP', 'mAP'), ('bbox_mAP_50', 'AP50'), ('bbox_mAP_75', 'AP75'))
SUBSETS = ('all', 'degraded', 'clean')
# the targets
MIN_DEGRADED_GAIN = 5.0  # AP50 points on degraded frames
MAX_CLEAN_LOSS = 0.5  # AP50 points on clean frames
MIN_DYNAMIC_KEEP = 0.99  # of the all-stage mAP, at delta 0.9
# over several generated datasets (mean, and every dataset)
MIN_PAST_GAIN, MIN_PAST_GAIN_EACH = 5.0, 3.0  # with past frames - without, AP50 degraded
MIN_MEAN_DEGRADED_GAIN, MIN_DEGRADED_GAIN_EACH = 7.0, 5.0  # +SSGA - base, AP50 degraded
MIN_CLEAN_CHANGE_EACH = -0.5  # +SSGA - base, AP50 clean (the mean must not be below 0)
# latency over the base detector with the same proposals, toy configs (the cost issue)
MAX_LATENCY_ALL_STAGES, MAX_LATENCY_ONE_STAGE = 1.5, 1.15


class Runs:
    """The scored runs of a study directory, by run name."""

    def __init__(self, study_dir: str):
        self.dir = study_dir

    def metric(self, run: str, key: str = 'bbox_mAP', subset: str = 'all') -> float:
        path = osp.join(self.dir, 'test', run, 'test.leaderboard.json')
        with open(path) as f:
            subsets = json.load(f)['subsets']
        if subset not in subsets or key not in subsets[subset]:
            raise KeyError(f'{path}: no {key} on the {subset!r} frames')
        return 100 * subsets[subset][key]

    def stages(self, run: str) -> Optional[float]:
        """Mean stages used per frame; None for the base detector (no stages file)."""
        path = osp.join(self.dir, 'test', run, 'stages_used_test.json')
        if not osp.exists(path):
            return None
        with open(path) as f:
            return json.load(f)['mean']


def table(header, rows) -> str:
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    lines += ['| ' + ' | '.join(cell(v) for v in row) + ' |' for row in rows]
    return '\n'.join(lines)


def cell(value) -> str:
    """Metrics (percent) with one decimal; ``two`` marks stage means and FPS ratios."""
    if value is None:
        return '-'
    if isinstance(value, float):
        return f'{value:.1f}'
    return str(value)


def two(value: Optional[float]) -> Optional[str]:
    return None if value is None else f'{value:.2f}'


def main_comparison(runs: Runs, bench: Optional[dict]) -> tuple:
    """Rows of base / +SSGA delta 0.9 / +SSGA all stages, and the difference rows."""
    names = [('base', 'base'), ('+SSGA delta 0.9', 'ssga4_d0.9'),
             ('+SSGA all 4 stages', 'ssga4_all')]
    ratio = {r['delta']: r['fps'] / bench['base_fps'] for r in bench['rows']} if bench else {}
    fps_ratio = {'base': 1.0, 'ssga4_d0.9': ratio.get(0.9), 'ssga4_all': ratio.get(1.0)}
    header = ['model'] + [f'{m} {s}' for s in SUBSETS for _, m in METRICS] + [
        'mean stages', 'FPS / base FPS']
    values = {run: [runs.metric(run, k, s) for s in SUBSETS for k, _ in METRICS]
              for _, run in names}
    rows = [[label] + values[run] + [two(runs.stages(run)), two(fps_ratio[run])]
            for label, run in names]
    for label, run in names[1:]:
        diff = [b - a for a, b in zip(values['base'], values[run])]
        rows.append([f'{label} - base'] + [f'{d:+.1f}' for d in diff] + ['', ''])
    return header, rows


def targets(runs: Runs) -> list:
    """(target, measured, met) for the issue's three targets."""
    base_deg = runs.metric('base', 'bbox_mAP_50', 'degraded')
    base_clean = runs.metric('base', 'bbox_mAP_50', 'clean')
    out = []
    for run, label in (('ssga4_d0.9', 'delta 0.9'), ('ssga4_all', 'all stages')):
        gain = runs.metric(run, 'bbox_mAP_50', 'degraded') - base_deg
        loss = base_clean - runs.metric(run, 'bbox_mAP_50', 'clean')
        out.append((f'+SSGA ({label}) AP50 degraded >= base + {MIN_DEGRADED_GAIN}',
                    f'{gain:+.1f}', gain >= MIN_DEGRADED_GAIN))
        out.append((f'+SSGA ({label}) AP50 clean >= base - {MAX_CLEAN_LOSS}',
                    f'{-loss:+.1f}', loss <= MAX_CLEAN_LOSS))
    keep = runs.metric('ssga4_d0.9') / runs.metric('ssga4_all')
    stages = runs.stages('ssga4_d0.9')
    out.append((f'delta 0.9 keeps >= {MIN_DYNAMIC_KEEP:.0%} of the all-stage mAP with fewer '
                f'than 4 stages on average', f'{keep:.1%} with {stages:.2f} stages',
                keep >= MIN_DYNAMIC_KEEP and stages < 4))
    return out


def speed_section(bench: dict) -> list:
    """Every delta the benchmark timed (delta -1.0: the first stage only), side by side with
    the base in one run, and the latency targets, against the base that keeps as many
    proposals as SSGA refines (mmdet's own test_cfg when it already does)."""
    rows = sorted(bench['rows'], key=lambda r: -r['stages'])
    ratio = lambda r: r['matched_latency_ratio'] or r['latency_ratio']  # noqa: E731
    out = ['### Speed', '',
           f'Online, batch 1, data loading excluded, {bench.get("num_frames", "the")} val '
           f'frames, on {bench["device"]}; each row timed side by side with the base detector '
           f'in one run (same frames, interleaved)' + (
               f', the median of {bench["repeats"]} passes over them.'
               if bench.get('repeats', 1) > 1 else '.'), '',
           table(['delta', 'mean stages', 'ms / frame', 'latency / base'],
                 [[r['delta'], two(r['stages']), f'{1e3 * r["seconds"]:.1f}',
                   f'{ratio(r):.2f}x'] for r in rows]), '']
    checks = []
    for stages, limit in ((4.0, MAX_LATENCY_ALL_STAGES), (1.0, MAX_LATENCY_ONE_STAGE)):
        row = next((r for r in rows if r['stages'] == stages), None)
        if row is not None:
            checks.append((f'{stages:.0f} stage{"s" if stages > 1 else ""}: latency <= '
                           f'{limit:.2f}x the base', f'{ratio(row):.3f}x',  # decided there
                           'yes' if ratio(row) <= limit else 'NO'))
    if checks:
        out += [table(['target', 'measured', 'met'], checks), '']
    return out


def dataset_dirs(study_dir: str, meta: dict) -> Dict[str, str]:
    """Data seed -> the directory of its runs (the study's own for the first dataset)."""
    found = meta.get('datasets') or {'0': '.'}
    return {seed: osp.normpath(osp.join(study_dir, rel)) for seed, rel in found.items()}


def headline(runs: Runs, base: str = 'base', model: str = 'ssga4') -> dict:
    """One model's headline numbers (AP50 and mAP, percent) against its base: the runs
    ``base``, ``<model>_all``, ``<model>_single`` and ``<model>_d0.9``."""
    ap50 = {run: {s: runs.metric(run, 'bbox_mAP_50', s) for s in SUBSETS}
            for run in (base, f'{model}_all', f'{model}_single')}
    ssga, single, base = ap50[f'{model}_all'], ap50[f'{model}_single'], ap50[base]
    return dict(
        base_degraded=base['degraded'], ssga_degraded=ssga['degraded'],
        gain_degraded=ssga['degraded'] - base['degraded'],
        gain_clean=ssga['clean'] - base['clean'], gain_all=ssga['all'] - base['all'],
        past_gain=ssga['degraded'] - single['degraded'],
        past_gain_clean=ssga['clean'] - single['clean'],
        single_gain_degraded=single['degraded'] - base['degraded'],
        keep=runs.metric(f'{model}_d0.9') / runs.metric(f'{model}_all'),
        stages=runs.stages(f'{model}_d0.9'))


def mean_std(values: list) -> tuple:
    mean = sum(values) / len(values)
    if len(values) < 2:
        return mean, None
    return mean, (sum((v - mean) ** 2 for v in values) / (len(values) - 1)) ** 0.5


HEADLINE_COLUMNS = (('base AP50 degraded', 'base_degraded', '{:.1f}'),
                    ('+SSGA AP50 degraded', 'ssga_degraded', '{:.1f}'),
                    ('+SSGA - base: degraded', 'gain_degraded', '{:+.1f}'),
                    ('clean', 'gain_clean', '{:+.1f}'), ('all', 'gain_all', '{:+.1f}'),
                    ('past frames - none: degraded', 'past_gain', '{:+.1f}'),
                    ('clean', 'past_gain_clean', '{:+.1f}'),
                    ('no past frames - base: degraded', 'single_gain_degraded', '{:+.1f}'),
                    ('delta 0.9: mAP kept', 'keep', '{:.1%}'),
                    ('delta 0.9: stages', 'stages', '{:.2f}'))


def headline_table(numbers: Dict[str, dict]) -> tuple:
    """Rows of ``headline`` numbers by name, then their mean (and std over several):
    (rows, {key: (mean, std)})."""
    columns = HEADLINE_COLUMNS
    rows = [[name] + [fmt.format(n[key]) for _, key, fmt in columns]
            for name, n in numbers.items()]
    stats = {key: mean_std([n[key] for n in numbers.values()]) for _, key, _ in columns}
    rows.append(['mean'] + [fmt.format(stats[key][0]) for _, key, fmt in columns])
    if len(numbers) > 1:
        rows.append(['std'] + [fmt.replace('+', '').format(stats[key][1])
                               for _, key, fmt in columns])
    return rows, stats


def datasets_section(study_dir: str, meta: dict) -> tuple:
    """The headline rows on every generated dataset, their mean and spread, and the targets
    that must hold on the mean and on each dataset: (report lines, {key: (mean, std)}).
    With several training seeds (``--train-seeds``) a row per dataset and seed, and the
    targets read each dataset's mean over its seeds, so that one unlucky training of a
    dataset's base does not pass for the dataset's own result."""
    dirs = dataset_dirs(study_dir, meta)
    frames = meta.get('num_frames') or {}  # recorded since the study took --num-frames
    replicas = meta.get('train_seed_dirs') or {}  # data seed -> training seed k > 0 -> dir
    numbers, per_dataset = {}, {}
    for seed, d in dirs.items():
        name = seed + (f' ({frames[seed]}-frame videos)' if seed in frames else '')
        numbers[name] = headline(Runs(d))
        runs = [numbers[name]]
        for k, rel in sorted(replicas.get(seed, {}).items(), key=lambda item: int(item[0])):
            runs.append(headline(Runs(osp.normpath(osp.join(study_dir, rel)))))
            numbers[f'{name}, training seed {k}'] = runs[-1]
        per_dataset[name] = {key: sum(n[key] for n in runs) / len(runs) for key in runs[0]}
    columns = HEADLINE_COLUMNS
    rows, stats = headline_table(numbers)
    seeds_text = ''
    if replicas:
        per_rows, stats = headline_table(per_dataset)
        seeds_text = (f' Every dataset trained with training seeds '
                      f'{", ".join(map(str, meta.get("train_seeds", [])))} (base and finetune; '
                      f'0 is the configs\' own): a row per training, then per dataset the mean '
                      f'over its seeds, which the targets read.')

    def each(key):
        return min(n[key] for n in per_dataset.values())
    checks = [
        (f'past frames - none, AP50 degraded: mean >= +{MIN_PAST_GAIN}, each >= '
         f'+{MIN_PAST_GAIN_EACH}',
         f'{stats["past_gain"][0]:+.1f} (lowest {each("past_gain"):+.1f})',
         stats['past_gain'][0] >= MIN_PAST_GAIN and each('past_gain') >= MIN_PAST_GAIN_EACH),
        (f'+SSGA - base, AP50 degraded: mean >= +{MIN_MEAN_DEGRADED_GAIN}, each >= '
         f'+{MIN_DEGRADED_GAIN_EACH}',
         f'{stats["gain_degraded"][0]:+.1f} (lowest {each("gain_degraded"):+.1f})',
         stats['gain_degraded'][0] >= MIN_MEAN_DEGRADED_GAIN
         and each('gain_degraded') >= MIN_DEGRADED_GAIN_EACH),
        (f'+SSGA - base, AP50 clean: mean >= 0, each >= {MIN_CLEAN_CHANGE_EACH}',
         f'{stats["gain_clean"][0]:+.1f} (lowest {each("gain_clean"):+.1f})',
         stats['gain_clean'][0] >= 0 and each('gain_clean') >= MIN_CLEAN_CHANGE_EACH),
        (f'delta 0.9 keeps >= {MIN_DYNAMIC_KEEP:.0%} of the all-stage mAP (mean) with fewer '
         f'than 4 stages', f'{stats["keep"][0]:.1%} with {stats["stages"][0]:.2f} stages',
         stats['keep'][0] >= MIN_DYNAMIC_KEEP and stats['stages'][0] < 4)]
    header = ['data seed'] + [c for c, _, _ in columns]
    return ['## Headline on every generated dataset', '',
            f'ToyVID generated with data seeds {", ".join(per_dataset)}; each dataset has its '
            f'own base training and SSGA finetune (4 stages), scored on its own val videos. '
            f'AP50 in percent; "past frames - none" is +SSGA minus the same model on the val '
            f'frames cut into one-frame videos.{seeds_text}', '',
            table(header, rows), ''] + (
            ['Per dataset, the mean over its training seeds:', '',
             table(header, per_rows), ''] if replicas else []) + [
            'Targets over the datasets:', '',
            table(['target', 'measured', 'met'], [(t, m, 'yes' if ok else 'NO')
                                                  for t, m, ok in checks]), ''], stats


# the columns of versus_table (the temperature and memory sections)
VERSUS_COLUMNS = (('AP50 degraded', 'degraded'), ('AP50 clean', 'clean'), ('AP50 all', 'all'))


def versus_table(dirs: Dict[str, str], other: str, label: str,
                 shipped: str = 'ssga4_all') -> tuple:
    """(header, rows): per dataset, AP50 of the ``shipped`` run and of the ``other`` run
    (``label``) and their difference on degraded, clean and all frames, then the mean and,
    over several datasets, the spread of the difference."""
    numbers = {}
    for seed, d in dirs.items():
        runs = Runs(d)
        numbers[seed] = {key: (runs.metric(shipped, 'bbox_mAP_50', key),
                               runs.metric(other, 'bbox_mAP_50', key))
                         for _, key in VERSUS_COLUMNS}
    header = ['data seed'] + [f'{column}: {who}' for column, _ in VERSUS_COLUMNS
                              for who in ('shipped', label, f'shipped - {label}')]
    rows = [[seed] + [v for _, key in VERSUS_COLUMNS
                      for v in (n[key][0], n[key][1], f'{n[key][0] - n[key][1]:+.1f}')]
            for seed, n in numbers.items()]
    diffs = {key: mean_std([n[key][0] - n[key][1] for n in numbers.values()])
             for _, key in VERSUS_COLUMNS}
    rows.append(['mean'] + [v for _, key in VERSUS_COLUMNS for v in (
        mean_std([n[key][0] for n in numbers.values()])[0],
        mean_std([n[key][1] for n in numbers.values()])[0], f'{diffs[key][0]:+.1f}')])
    if len(numbers) > 1:
        rows.append(['std of the difference'] + [v for _, key in VERSUS_COLUMNS
                                                 for v in ('', '', f'{diffs[key][1]:.1f}')])
    return header, rows


def temperature_section(study_dir: str, meta: dict) -> list:
    """Section "The scoring temperature": on every dataset, the shipped model scored as
    its config says (its stages' logits divided by ``test_cfg.temperature``) against the
    same model scored with T = 1, the paper's; empty for a study without those runs."""
    dirs = dataset_dirs(study_dir, meta)
    if not all(osp.exists(osp.join(d, 'test', 'ssga4_t1', 'test.leaderboard.json'))
               for d in dirs.values()):
        return []
    header, rows = versus_table(dirs, 'ssga4_t1', 'T = 1')
    temperature = scored_test_cfg(study_dir).get('temperature', 1.0)
    bases = {seed: [Runs(d).metric('base', 'bbox_mAP_50', s) for s in ('degraded', 'clean')]
             for seed, d in dirs.items()}
    base_text = '; '.join(f'{seed}: {deg:.1f} / {clean:.1f}' for seed, (deg, clean)
                          in bases.items())
    return ['## The scoring temperature', '',
            f'The shipped model reports its last stage\'s logits divided by T = {temperature} '
            f'(`model.ssga_head.test_cfg.temperature`); "T = 1" scores the same model with '
            f'the logits as they are (the paper\'s scoring). The stages and the stop are the '
            f'same either way. Every stage, AP50 in percent; the base detector\'s AP50 '
            f'degraded / clean per dataset: {base_text}.', '', table(header, rows), '']


def memory_section(study_dir: str, meta: dict) -> list:
    """Section "The memory" (part ``memory``): on every dataset, the shipped memory (each
    proposal with its base embedding, and the best objects' B_0 re-embedded) against every
    B_0 re-embedded (``memory_regressed``), and both timed over the base; empty for a study
    without those runs."""
    dirs = dataset_dirs(study_dir, meta)
    if not all(osp.exists(osp.join(d, 'test', 'memory_regressed_all', 'test.leaderboard.json'))
               for d in dirs.values()):
        return []
    header, rows = versus_table(dirs, 'memory_regressed_all', 'every B_0')
    objects, best = trained_memory_sizes(study_dir)
    out = ['## The memory: which boxes a frame leaves for the next ones', '',
           f'The shipped memory keeps each of a frame\'s {objects} proposals with the embedding '
           f'the base box head computed from it, and beside them the regressed boxes B_0 of '
           f'its {best} best-scoring objects, embedded anew (`model.adapter.memory_boxes='
           f'\'proposals_and_best\'`, `reembed_objects={best}`); "every B_0" re-embeds all '
           f'{objects} B_0 and keeps only them (`memory_boxes=\'regressed\'`, variant '
           f'`memory_regressed`), a box-head pass on {objects} RoIs per frame instead of '
           f'{best}. Each finetuned the same way on every dataset, scored with every stage; '
           f'AP50 in percent.', '', table(header, rows), '']
    names = (('benchmark.json', 'shipped'), ('benchmark_memory_regressed.json', 'every B_0'))
    if all(osp.exists(osp.join(study_dir, name)) for name, _ in names):
        timed = [f'{label} {latency_ratio(study_dir, name, 1.0):.2f}x with 4 stages, '
                 f'{latency_ratio(study_dir, name, -1.0):.2f}x with the first stage alone'
                 for name, label in names]
        with open(osp.join(study_dir, names[1][0])) as f:
            device = json.load(f)['device']
        out += [f'Latency over the base detector, each model timed side by side with it in '
                f'its own run (first dataset, on {device}): {"; ".join(timed)}.', '']
    return out


def dumped_model_cfg(study_dir: str, work_dir: str) -> dict:
    """The ``model`` dict of the config mmengine dumped into ``work_dir`` (of a training or
    a scoring, relative to the study), so that the report's prose follows the config the
    run had; {} for a run without one."""
    from glob import glob
    dumped = sorted(glob(osp.join(study_dir, work_dir, '*.py')))
    if not dumped:
        return {}
    from mmengine.config import Config
    return Config.fromfile(dumped[0]).model.to_dict()


def trained_memory_sizes(study_dir: str, model: str = 'ssga4') -> tuple:
    """(objects per frame, best objects re-embedded) of the two-stage adapter the trained
    ``model`` ran with; ('N', 'K') for a run without a dumped config."""
    adapter = dumped_model_cfg(study_dir, model).get('adapter', {})
    return adapter.get('num_objects', 'N'), adapter.get('reembed_objects', 'K')


def scored_test_cfg(study_dir: str, run: str = 'ssga4_all') -> dict:
    """The SSGA head's ``test_cfg`` the scoring ``run`` had ({} without a dump)."""
    return dumped_model_cfg(study_dir, osp.join('test', run)).get('ssga_head', {}).get(
        'test_cfg', {})


def detr_section(runs: Runs, study_dir: str, meta: dict) -> list:
    """Section "DETR-family base" (the study's part ``detr``): SSGA on the toy DINO, one
    dataset, one row per finetune seed; nothing for a study made without that part."""
    seeds = meta.get('detr_finetune_seeds')
    if 'detr' not in meta.get('parts', []) or not seeds:
        return []
    title = '## SSGA on a DETR-family base: DINO'
    models = {str(seed): f'dino_ssga4_seed{seed}' for seed in seeds}
    missing = missing_detr_runs(runs, models.values())
    if missing:
        return [title, '', f'Not in this study directory: runs {", ".join(missing)}.', '']
    numbers = {seed: headline(runs, 'dino_base', model) for seed, model in models.items()}
    rows, stats = headline_table(numbers)
    base = [runs.metric('dino_base', 'bbox_mAP_50', s) for s in SUBSETS]
    latency = {delta: latency_ratio(study_dir, 'benchmark_dino.json', delta)
               for delta in (1.0, 0.9, -1.0)}
    checks = detr_checks(numbers, stats)
    out = [title, '',
           f'`{meta["detr_base_config"]}` (trained from the dataset-0 Faster R-CNN base\'s '
           f'backbone), frozen, with SSGA finetuned on it (`{meta["detr_ssga_config"]}`) under '
           f'training seeds {", ".join(models)}: the rows are finetune seeds on dataset 0, '
           f'not datasets. DINO base AP50 all / degraded / clean: '
           f'{" / ".join(f"{v:.1f}" for v in base)}.', '',
           table(['finetune seed'] + [c for c, _, _ in HEADLINE_COLUMNS], rows), '',
           table(['target', 'measured', 'met'], [(t, m, 'yes' if ok else 'NO')
                                                  for t, m, ok in checks]), '',
           nms_base_line(runs, models.values()), '']
    if latency[1.0] is not None:
        out += [f'Latency over the DINO base, side by side in one run (`benchmark_dino.json`, '
                f'seed-{next(iter(models))} model): 4 stages {latency[1.0]:.2f}x, delta 0.9 '
                f'{latency[0.9]:.2f}x, 1 stage {latency[-1.0]:.2f}x.', '']
    return out


def detr_checks(numbers: Dict[str, dict], stats: dict) -> list:
    """The DETR-family target, on the mean of the rows (seeds or datasets)."""
    def lowest(key):
        return min(n[key] for n in numbers.values())
    return [
        (f'+SSGA - base, AP50 degraded: mean >= +{MIN_DEGRADED_GAIN}',
         f'{stats["gain_degraded"][0]:+.1f} (lowest {lowest("gain_degraded"):+.1f})',
         stats['gain_degraded'][0] >= MIN_DEGRADED_GAIN),
        (f'+SSGA - base, AP50 clean: mean >= -{MAX_CLEAN_LOSS}',
         f'{stats["gain_clean"][0]:+.1f} (lowest {lowest("gain_clean"):+.1f})',
         stats['gain_clean'][0] >= -MAX_CLEAN_LOSS)]


def missing_detr_runs(runs: Runs, models) -> list:
    needed = ['dino_base', 'dino_base_nms'] + [f'{m}_{k}' for m in models
                                               for k in ('all', 'd0.9', 'single')]
    return [r for r in needed
            if not osp.exists(osp.join(runs.dir, 'test', r, 'test.leaderboard.json'))]


def nms_base_line(runs: Runs, models) -> str:
    """SSGA's DETR-family detections go through NMS (its stages learn one-to-many): the
    DINO base through the same NMS, and the mean gain over it, beside the plain base's."""
    nms = {s: runs.metric('dino_base_nms', 'bbox_mAP_50', s) for s in SUBSETS}
    gain = {s: mean_std([headline_gain(runs, 'dino_base_nms', m, s) for m in models])[0]
            for s in ('degraded', 'clean')}
    return (f'Like for like: the DINO base through the same NMS as +SSGA\'s detections (the '
            f'first model with no stage, `max_stages=0`) has AP50 all / degraded / clean '
            f'{" / ".join(f"{nms[s]:.1f}" for s in SUBSETS)}; +SSGA (all stages) over it: '
            f'degraded {gain["degraded"]:+.1f}, clean {gain["clean"]:+.1f} (mean).')


def detr_datasets_section(study_dir: str, meta: dict) -> list:
    """Section "DINO on every generated dataset" (part ``detr_datasets``): each dataset's own
    DINO base and SSGA finetune (training seed 0), with the spread over datasets."""
    seeds = meta.get('detr_datasets') or []
    if len(seeds) < 2:
        return []
    title = '## SSGA on DINO on every generated dataset'
    dirs = dataset_dirs(study_dir, meta)
    model = f'dino_ssga4_seed{meta["detr_finetune_seeds"][0]}'
    missing = {seed: missing_detr_runs(Runs(dirs[seed]), [model]) for seed in seeds}
    if any(missing.values()):
        return [title, '', 'Not in this study directory: ' + '; '.join(
            f'dataset {seed}: runs {", ".join(m)}' for seed, m in missing.items() if m) + '.',
            '']
    numbers = {seed: headline(Runs(dirs[seed]), 'dino_base', model) for seed in seeds}
    rows, stats = headline_table(numbers)
    nms = {seed: {s: headline_gain(Runs(dirs[seed]), 'dino_base_nms', model, s)
                  for s in ('degraded', 'clean')} for seed in seeds}
    checks = detr_checks(numbers, stats)
    return [title, '',
            f'Each dataset\'s own DINO base (from its own Faster R-CNN base\'s backbone) and '
            f'SSGA finetune `{model}`, scored as above.', '',
            table(['data seed'] + [c for c, _, _ in HEADLINE_COLUMNS], rows), '',
            table(['target', 'measured', 'met'], [(t, m, 'yes' if ok else 'NO')
                                                  for t, m, ok in checks]), '',
            'Over the DINO base through the same NMS, AP50 degraded / clean: ' + ', '.join(
                f'dataset {seed} {g["degraded"]:+.1f} / {g["clean"]:+.1f}'
                for seed, g in nms.items()) + '.', '']


def headline_gain(runs: Runs, base: str, model: str, subset: str) -> float:
    return (runs.metric(f'{model}_all', 'bbox_mAP_50', subset)
            - runs.metric(base, 'bbox_mAP_50', subset))


def plot_bars(path: str, groups: Dict[str, list], labels: list, ylabel: str, title: str):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    width = 0.8 / len(groups)
    for i, (name, values) in enumerate(groups.items()):
        xs = [x + (i - (len(groups) - 1) / 2) * width for x in range(len(labels))]
        bars = ax.bar(xs, values, width, label=name)
        ax.bar_label(bars, fmt='%.1f', fontsize=7)
    ax.set_xticks(range(len(labels)), labels)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_lines(path: str, xs: list, series: Dict[str, list], xlabel: str, ylabel: str,
               title: str, right: Optional[tuple] = None):
    """``right``: (label, values) drawn on a second y axis."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for name, values in series.items():
        points = [(x, v) for x, v in zip(xs, values) if v is not None]
        ax.plot([p[0] for p in points], [p[1] for p in points], 'o-', label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_xticks(xs)
    handles = ax.get_legend_handles_labels()
    if right:
        ax2 = ax.twinx()
        ax2.plot(xs, right[1], 's--', color='tab:red', label=right[0])
        ax2.set_ylabel(right[0], color='tab:red')
        extra = ax2.get_legend_handles_labels()
        handles = (handles[0] + extra[0], handles[1] + extra[1])
    ax.legend(*handles, fontsize=8, loc='best')
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------ peers: SELSA, box rescoring
# label, scored run, benchmark json (timed side by side with its base) and its row's delta,
# trained model whose checkpoint holds the parameters the method adds (None: adds none)
PEERS = (('base', 'base', None, None, None),
         ('base + rescoring', 'base_rescored', 'benchmark_base_rescored.json', None, None),
         ('+SELSA (4 past frames)', 'selsa4', 'benchmark_selsa4.json', None, 'selsa4'),
         ('+SSGA (4 stages)', 'ssga4_all', 'benchmark.json', 1.0, 'ssga4'),
         ('+SSGA + rescoring', 'ssga4_rescored', 'benchmark_ssga4_rescored.json', 1.0,
          'ssga4'))
MIN_SELSA_DEGRADED_GAIN = 3.0  # AP50 points on degraded frames: a real peer
# SELSA's design choices, each a run trained with that one setting changed
SELSA_CHOICES = (
    ('the paper\'s cosine similarity instead of mmtracking\'s scaled dot product (a bounded '
     'similarity keeps the softmax over hundreds of reference proposals nearly uniform)',
     'selsa4_cosine'),
    ('its aggregators\' output maps starting at zero (SELSA starts as its base, but their '
     'other maps get no gradient until those have grown)', 'selsa4_zero_init'))


def latency_ratio(study_dir: str, bench_name: Optional[str],
                  delta: Optional[float]) -> Optional[float]:
    """A model's per-frame latency over its base detector's, both timed in one benchmark
    run (the row of that ``delta``; None for models without one); 1.0 for the base."""
    if bench_name is None:
        return 1.0
    path = osp.join(study_dir, bench_name)
    if not osp.exists(path):
        return None
    with open(path) as f:
        bench = json.load(f)
    row = next((r for r in bench['rows'] if r.get('delta') == delta), None)
    if row is None:
        raise KeyError(f'{path}: no row with delta {delta}')
    return bench['base_fps'] / row['fps']


def extra_parameters(study_dir: str, model: Optional[str]) -> Optional[int]:
    """Parameters a trained video model adds to its base detector: its checkpoint's tensors
    outside ``detector.``; 0 for a model that adds none, None without a checkpoint."""
    if model is None:
        return 0
    pointer = osp.join(study_dir, model, 'last_checkpoint')
    if not osp.exists(pointer):
        return None
    import torch
    import ssga_mmdet  # noqa: F401  (lets torch read mmengine's checkpoints)
    with open(pointer) as f:
        state = torch.load(f.read().strip(), map_location='cpu')['state_dict']
    return sum(v.numel() for k, v in state.items() if not k.startswith('detector.'))


def peers_section(runs: Runs, study_dir: str) -> list:
    """Section "Peers": the five models side by side, SELSA's target, SSGA vs SELSA; only a
    note naming the missing runs for a study made before the peers were part of it."""
    needed = [run for _, run, _, _, _ in PEERS] + ['selsa4_single'] + [
        r for _, r in SELSA_CHOICES]
    missing = [r for r in needed
               if not osp.exists(osp.join(runs.dir, 'test', r, 'test.leaderboard.json'))]
    if missing:
        return ['## Peers: SELSA and online box rescoring', '',
                f'Not in this study directory: runs {", ".join(missing)}.', '']
    header = ['model'] + [f'{m} {s}' for s in SUBSETS for _, m in METRICS] + [
        'extra params (M)', 'latency / base']
    values = {run: [runs.metric(run, k, s) for s in SUBSETS for k, _ in METRICS]
              for _, run, _, _, _ in PEERS}
    rows, latency = [], {}
    for label, run, bench, delta, model in PEERS:
        params = extra_parameters(study_dir, model)
        latency[run] = latency_ratio(study_dir, bench, delta)
        rows.append([label] + values[run] + [
            None if params is None else f'{params / 1e6:.3f}', two(latency[run])])
    for label, run, _, _, _ in PEERS[1:]:
        diff = [b - a for a, b in zip(values['base'], values[run])]
        rows.append([f'{label} - base'] + [f'{d:+.1f}' for d in diff] + ['', ''])
    diff = [a - b for a, b in zip(values['ssga4_all'], values['selsa4'])]
    rows.append(['+SSGA - +SELSA'] + [f'{d:+.1f}' for d in diff] + ['', ''])

    ap50 = {run: {s: runs.metric(run, 'bbox_mAP_50', s) for s in SUBSETS}
            for run in ('base', 'selsa4', 'selsa4_single', 'ssga4_all') + tuple(
                r for _, r in SELSA_CHOICES)}
    gain = ap50['selsa4']['degraded'] - ap50['base']['degraded']
    out = ['## Peers: SELSA and online box rescoring, side by side', '',
           'The same base checkpoint for every model; SELSA and SSGA finetuned on it for the '
           'same number of iterations (backbone, neck and RPN frozen in both; SELSA trains its '
           'box head with its aggregators, SSGA its stages). Rescoring (online Seq-NMS) '
           'trains nothing. Latency: per frame, over the base detector timed side by side in '
           'the same benchmark run. Extra parameters: what the method adds to the base.', '',
           table(header, rows), '',
           'Target:', '', table(['target', 'measured', 'met'], [
               (f'+SELSA AP50 degraded >= base + {MIN_SELSA_DEGRADED_GAIN}', f'{gain:+.1f}',
                'yes' if gain >= MIN_SELSA_DEGRADED_GAIN else 'NO')]), '',
           'SELSA without past frames (the val frames cut into one-frame videos, its '
           'references then copies of the current frame): AP50 all / degraded / clean ' +
           ' / '.join(f'{ap50["selsa4_single"][s]:.1f}' for s in SUBSETS) + ', with them ' +
           ' / '.join(f'{ap50["selsa4"][s]:.1f}' for s in SUBSETS) + '.', '',
           'SELSA\'s design choices, each trained the same way with one setting changed:', '']
    out += [f'- with {what}: AP50 all / degraded / clean ' +
            ' / '.join(f'{ap50[run][s]:.1f}' for s in SUBSETS) for what, run in SELSA_CHOICES]
    out += ['']
    out += ssga_vs_selsa(ap50, latency) + ['', '![peers](peers_ap50.png)', '']
    plot_bars(osp.join(study_dir, 'peers_ap50.png'),
              {label: [runs.metric(run, 'bbox_mAP_50', s) for s in SUBSETS]
               for label, run, _, _, _ in PEERS},
              list(SUBSETS), 'AP50 (%)', 'Peers: ToyVID val AP50 by frame type')
    return out


def ssga_vs_selsa(ap50: dict, latency: dict) -> list:
    """Where SSGA stands against SELSA, per subset and per unit of latency, in words."""
    lines = ['Where SSGA stands against SELSA (both with 4 past frames):', '']
    for s in SUBSETS:
        d = ap50['ssga4_all'][s] - ap50['selsa4'][s]
        leader = 'SSGA' if d > 0 else 'SELSA' if d < 0 else 'neither'
        lines.append(f'- {s} frames: {leader} ahead by {abs(d):.1f} AP50 (SSGA '
                     f'{ap50["ssga4_all"][s]:.1f}, SELSA {ap50["selsa4"][s]:.1f})')
    ssga_t, selsa_t = latency.get('ssga4_all'), latency.get('selsa4')
    if ssga_t is not None and selsa_t is not None:
        lines.append(f'- latency: SSGA {ssga_t:.2f}x the base per frame, SELSA '
                     f'{selsa_t:.2f}x')
        for name, run, t in (('SSGA', 'ssga4_all', ssga_t), ('SELSA', 'selsa4', selsa_t)):
            g = ap50[run]['degraded'] - ap50['base']['degraded']
            per = f'{g / (t - 1):+.1f}' if t > 1 else 'n/a (no added latency)'
            lines.append(f'- {name}: {g:+.1f} AP50 on degraded frames over the base, '
                         f'{per} per base-frame time added')
    return lines


def training_threads(meta: dict) -> str:
    """The torch thread counts the study's trainings ran with, as a sentence ('' when the
    study did not record them): the same seed at another count is another training."""
    threads = meta.get('training_threads')
    if not threads:
        return ''
    counts = set(threads.values())
    if len(counts) == 1 and None not in counts:
        n = counts.pop()
        said = f'Every training ran with {n} torch thread{"s" * (n != 1)}'
    else:
        said = 'Torch threads per training: ' + ', '.join(
            f'{name} {"unknown" if n is None else n}' for name, n in threads.items())
    return (f" {said} (a training's float-level order, and with it the trained model, "
            f"changes with its thread count: compare these rows with another study's only "
            f"where the counts agree).")


def write_report(study_dir: str) -> str:
    runs = Runs(study_dir)
    bench_path = osp.join(study_dir, 'benchmark.json')
    bench = json.load(open(bench_path)) if osp.exists(bench_path) else None
    meta_path = osp.join(study_dir, 'study.json')
    meta = json.load(open(meta_path)) if osp.exists(meta_path) else {}
    out = ['# ToyVID study: SSGA vs its frozen base detector, and the ablations', '']
    if meta:
        took = (f'the whole study took {meta["minutes"]:.1f} min' if not meta['skipped_steps']
                else f'the last invocation took {meta["minutes"]:.1f} min, reusing '
                     f'{len(meta["skipped_steps"])} earlier steps')
        first = (meta.get('data_seeds') or [0])[0]
        out += [f'Timed on {meta["device"]}; {took} (`{meta["command"]}`). Seeds fixed '
                f'(ToyVID seed {first} for sections 1-6, training seed 0). Each trained '
                f'variant differs from the shipped config `{meta["ssga_config"]}` only by the '
                f'options listed in `study.json`.{training_threads(meta)}', '']

    # 1. base vs +SSGA
    header, rows = main_comparison(runs, bench)
    out += ['## 1. Base vs +SSGA (ToyVID val, 24 videos, 480 frames)', '', table(header, rows),
            '']
    if bench:
        out += [f'FPS (batch 1, online, data loading excluded) on {bench["device"]}: base '
                f'{bench["base_fps"]:.1f}; the ratio is SSGA FPS / base FPS measured side by '
                f'side in one run.', '']
    out += ['Targets:', '', table(['target', 'measured', 'met'],
                                  [(t, m, 'yes' if ok else 'NO') for t, m, ok in targets(runs)]),
            '', '![base vs SSGA](main_ap50.png)', '']
    plot_bars(osp.join(study_dir, 'main_ap50.png'),
              {label: [runs.metric(run, 'bbox_mAP_50', s) for s in SUBSETS]
               for label, run in (('base', 'base'), ('+SSGA delta 0.9', 'ssga4_d0.9'),
                                  ('+SSGA all stages', 'ssga4_all'))},
              list(SUBSETS), 'AP50 (%)', 'ToyVID val AP50 by frame type')

    # does the gain come from the past frames?
    out += ['### Does the gain come from the past frames?', '',
            'The 4-stage model scored on the same val frames cut into one-frame videos: its '
            'stages then see only copies of the current frame, as at the start of a video.',
            '', table(['model'] + [f'AP50 {s}' for s in SUBSETS] + ['mAP all'], [
                [label] + [runs.metric(run, 'bbox_mAP_50', s) for s in SUBSETS] +
                [runs.metric(run)] for label, run in
                (('base', 'base'), ('+SSGA, no past frames', 'ssga4_single'),
                 ('+SSGA, 4 past frames', 'ssga4_all'))]), '']
    if bench:
        out += speed_section(bench)

    lines, stats = datasets_section(study_dir, meta)
    out += (lines + temperature_section(study_dir, meta) + memory_section(study_dir, meta)
            + detr_section(runs, study_dir, meta)
            + detr_datasets_section(study_dir, meta))
    if not osp.exists(osp.join(runs.dir, 'test', 'ssga1_all', 'test.leaderboard.json')):
        out += ['The ablations (sections 2-6) were not part of this study (`--parts`; '
                '`make study-full` runs them).', '']
        out += peers_section(runs, study_dir) if 'peers' in meta.get('parts', ['peers']) else []
        return _write(study_dir, out)
    spread = stats['gain_degraded'][1]
    out += ['**Sections 2-6 are measured on one dataset (the first) with one training seed '
            'each.** ' + (f'The headline\'s spread over datasets, std {spread:.1f} AP50 on '
                          f'degraded frames, is the scale of differences between their rows '
                          f'that means nothing.' if spread is not None else
                          'Run the study on several datasets (`--data-seeds`) to see the '
                          'spread that says which differences between rows mean nothing.'), '']

    # 2. number of frames / stages
    counts = [1, 2, 3, 4, 8]
    trained = {1: 'ssga1_all', 2: 'ssga2_all', 3: 'ssga3_all', 4: 'ssga4_all', 8: 'ssga8_all'}
    out += ['## 2. Number of frames = stages (each trained and run with that many)', '',
            table(['frames', 'mAP', 'AP50', 'AP75', 'AP50 degraded', 'AP50 clean'],
                  [[k, runs.metric(trained[k]), runs.metric(trained[k], 'bbox_mAP_50'),
                    runs.metric(trained[k], 'bbox_mAP_75'),
                    runs.metric(trained[k], 'bbox_mAP_50', 'degraded'),
                    runs.metric(trained[k], 'bbox_mAP_50', 'clean')] for k in counts]),
            '', '![frames](frames.png)', '']
    plot_lines(osp.join(study_dir, 'frames.png'), counts,
               {'mAP': [runs.metric(trained[k]) for k in counts],
                'AP50 degraded': [runs.metric(trained[k], 'bbox_mAP_50', 'degraded')
                                  for k in counts]},
               'frames / stages', '%', 'Number of past frames (base mAP '
               f'{runs.metric("base"):.1f})')

    # 3. reconfigurability
    run_k = {1: 'ssga4_max1', 2: 'ssga4_max2', 3: 'ssga4_max3', 4: 'ssga4_all'}
    out += ['## 3. Reconfigurability: one model trained with 4 stages, run with 1..4', '',
            table(['inference stages', 'trained with 4: mAP', 'trained with k: mAP',
                   'trained with 4: AP50 degraded', 'trained with k: AP50 degraded'],
                  [[k, runs.metric(run_k[k]), runs.metric(trained[k]),
                    runs.metric(run_k[k], 'bbox_mAP_50', 'degraded'),
                    runs.metric(trained[k], 'bbox_mAP_50', 'degraded')] for k in (1, 2, 3, 4)]),
            '', '![reconfigurability](reconfig.png)', '']
    plot_lines(osp.join(study_dir, 'reconfig.png'), [1, 2, 3, 4],
               {'trained with 4 stages': [runs.metric(run_k[k]) for k in (1, 2, 3, 4)],
                'trained with k stages': [runs.metric(trained[k]) for k in (1, 2, 3, 4)]},
               'inference stages k', 'mAP (%)', 'Reconfigurability')

    # 4. sampling order
    orders = (('ascending', 'asc'), ('descending', 'ssga4'), ('random', 'random'))
    out += ['## 4. Sampling order S, with and without the dynamic stop', '',
            table(['order', 'mAP all stages', 'AP50 degraded all stages', 'mAP delta 0.9',
                   'AP50 degraded delta 0.9', 'mean stages delta 0.9'],
                  [[label, runs.metric(f'{v}_all'),
                    runs.metric(f'{v}_all', 'bbox_mAP_50', 'degraded'), runs.metric(f'{v}_d0.9'),
                    runs.metric(f'{v}_d0.9', 'bbox_mAP_50', 'degraded'),
                    two(runs.stages(f'{v}_d0.9'))] for label, v in orders]),
            '', '![order](order.png)', '']
    plot_bars(osp.join(study_dir, 'order.png'),
              {'all stages': [runs.metric(f'{v}_all') for _, v in orders],
               'delta 0.9': [runs.metric(f'{v}_d0.9') for _, v in orders]},
              [label for label, _ in orders], 'mAP (%)', 'Sampling order')

    # 5. delta
    deltas = [1.0, 0.9, 0.8, 0.7, 0.5]
    run_d = {d: 'ssga4_all' if d == 1.0 else f'ssga4_d{d}' for d in deltas}
    fps = {r['delta']: r['fps'] for r in bench['rows']} if bench else {}
    rows = [[d, runs.metric(run_d[d]), runs.metric(run_d[d], 'bbox_mAP_50'),
             runs.metric(run_d[d], 'bbox_mAP_50', 'degraded'), two(runs.stages(run_d[d])),
             two(fps[d] / bench['base_fps']) if d in fps else None] for d in deltas]
    rows.append(['0.9, score-weighted predictions', runs.metric('ssga4_d0.9_predictions'),
                 runs.metric('ssga4_d0.9_predictions', 'bbox_mAP_50'),
                 runs.metric('ssga4_d0.9_predictions', 'bbox_mAP_50', 'degraded'),
                 two(runs.stages('ssga4_d0.9_predictions')), None])
    rows.append(['0.9, paper\'s rule (embeds)', runs.metric('ssga4_d0.9_embeds'),
                 runs.metric('ssga4_d0.9_embeds', 'bbox_mAP_50'),
                 runs.metric('ssga4_d0.9_embeds', 'bbox_mAP_50', 'degraded'),
                 two(runs.stages('ssga4_d0.9_embeds')), None])
    out += ['## 5. Dynamic-stop threshold delta (the 4-stage model)', '',
            'The stop compares two consecutive stages\' class probabilities (`stop_on='
            '\'scores\'`, the default); the last rows compare their score-weighted class '
            'distributions and boxes (`predictions`) and their embeddings dE_i and dE_{i-1}, '
            'as the paper does (`embeds`).', '',
            table(['delta', 'mAP', 'AP50', 'AP50 degraded', 'mean stages', 'FPS / base FPS'],
                  rows), '', '![delta](delta.png)', '']
    plot_lines(osp.join(study_dir, 'delta.png'), deltas,
               {'mAP': [runs.metric(run_d[d]) for d in deltas]}, 'delta', 'mAP (%)',
               'Dynamic stop', right=('mean stages', [runs.stages(run_d[d]) for d in deltas]))

    # 6. RoI source
    out += ['## 6. What stage i reads of the neighbour', '',
            'The shipped model reads the base box head\'s embedding of the neighbour\'s base box '
            'that overlaps the current box best, kept from when the neighbour was the current '
            'frame (the current object\'s own embedding where no box reaches IoU 0.5, or '
            'where the base scored the neighbour\'s box lower than the current object: '
            '`ungated_match` reads every match); '
            '`matched_rois` embeds the same boxes again in every stage from the neighbour\'s '
            'feature maps (the enlarged current box where none matches); `glimpse` embeds the '
            'enlarged current box (the paper\'s RoI).', '',
            table(['local features', 'mAP', 'AP50', 'AP75', 'AP50 degraded', 'AP50 clean'],
                  [[label, runs.metric(run), runs.metric(run, 'bbox_mAP_50'),
                    runs.metric(run, 'bbox_mAP_75'), runs.metric(run, 'bbox_mAP_50', 'degraded'),
                    runs.metric(run, 'bbox_mAP_50', 'clean')]
                   for label, run in (('matched boxes, kept embeddings (shipped)', 'ssga4_all'),
                                      ('the same, every match read', 'ungated_match_all'),
                                      ('matched RoIs, embedded per stage', 'matched_rois_all'),
                                      ('glimpse RoIs, embedded per stage', 'glimpse_all'))]),
            '']

    # 7. What a stage learns from: its labels and the neighbour's features
    out += ['## 7. Stage labels and local features', '',
            'Two-stage stages are labelled on the box they refine, B_{i-1} (Cascade R-CNN, '
            'the default), or on the proposals the base classified (`model.adapter.'
            'stage_targets=rois`); the neighbour\'s matched box reaches a stage embedded by the '
            'base\'s frozen box head (the toy config\'s) or, as an RoI, through a new grouped '
            'conv (REGO\'s, `local_features=roi_conv` on the RoI-reading config).', '',
            variants_table(runs, 'variant', (('B_{i-1} labels, base box head (shipped)',
                                              'ssga4_all'),
                                             ('proposal labels', 'rois_labels_all'),
                                             ('grouped conv features', 'roi_conv_all'))),
            '']

    # 8. The lean stage against the paper's width
    out += ['## 8. Stage width', '',
            'The shipped stage aggregates in 128-d with sigma in that width and a linear N_box; '
            'the paper\'s is at the embedding width (256-d, sigma on the combined embedding, '
            'an MLP N_box) and reads a grouped conv of a 7 x 7 RoI of 2 x 2 samples; the narrow '
            'one is the shipped stage in 64-d.', '',
            variants_table(runs, 'stage', (('lean (shipped)', 'ssga4_all'),
                                           ('the paper\'s', 'wide_stage_all'),
                                           ('narrow (64-d)', 'narrow_stage_all'))),
            '']
    out += peers_section(runs, study_dir)
    return _write(study_dir, out)


def variants_table(runs: Runs, kind: str, labelled_runs) -> str:
    """mAP and AP50 all / degraded / clean of (label, run) pairs."""
    return table([kind, 'mAP', 'AP50', 'AP50 degraded', 'AP50 clean'],
                 [[label, runs.metric(run)] + [runs.metric(run, 'bbox_mAP_50', s) for s in SUBSETS]
                  for label, run in labelled_runs])


def _write(study_dir: str, lines: list) -> str:
    path = osp.join(study_dir, 'report.md')
    with open(path, 'w') as f:
        f.write('\n'.join(lines) + '\n')
    return path


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('study_dir', help='the --work-dir of tools/toy_vid_study.py')
    print(f'report written to {write_report(parser.parse_args().study_dir)}')


if __name__ == '__main__':
    main()
