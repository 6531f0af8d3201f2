"""Rewrite the model-zoo tables of ``configs/{ssga,smca_detr,selsa}/README.md`` and their
``metafile.yml`` (OpenMMLab's model-index schema) from the configs that exist and the ToyVID
study's outputs:

    python tools/misc/update_model_zoo.py [--study work_dirs/toy_study]

It also copies the study's ``report.md`` into ``docs/results.md``, the results page, and with
``--unseen-study DIR`` the report of a study run on other data seeds (``tools/toy_vid_study.py
--data-seeds ...``: datasets no setting was chosen on) into ``docs/results_unseen.md``.

In a README only the text between ``<!-- model-zoo:KEY -->`` and ``<!-- /model-zoo:KEY -->``
is rewritten (KEY: a dataset of ``DATASETS``). ToyVID figures are read from the study's
``study.json``, ``test/<run>/test.leaderboard.json``, ``stages_used_test.json`` and
``benchmark*.json`` (``tools/toy_vid_study.py``); without a study the table says how to
measure them. The other datasets are listed as not trained here (their recipe is in the
README's own text). The metafile is written whole: rerun after ``make study`` or when a
config is added.
"""
import argparse
import json
import os
import os.path as osp
import re

import yaml

from ssga_mmdet.version import __version__

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))
# config-name suffix -> (dataset, what the config trains on, task)
DATASETS = {
    'toyvid': ('ToyVID', 'ToyVID', 'Video Object Detection'),
    'imagenetvid': ('ImageNet VID', 'ImageNet VID + DET', 'Video Object Detection'),
    'coco': ('COCO', 'COCO', 'Object Detection'),
}
COLLECTIONS = {  # config folder -> its Collection (metafile)
    'ssga': {
        'Name': 'SSGA-Net',
        'Metadata': {'Training Techniques': ['AdamW', 'Gradient Clip', 'Frozen base detector'],
                     'Architecture': ['Stepwise global-local aggregation', 'RoIAlign',
                                      'Multi-head cross-attention', 'Dynamic stop']},
        'Paper': {'URL': 'https://arxiv.org/abs/2405.18857',
                  'Title': 'SSGA-Net: Stepwise Spatial Global-local Aggregation Networks '
                           'for Autonomous Driving'},
        'Code': 'ssga_mmdet/models/ssga/ssga_video_detector.py'},
    'smca_detr': {
        'Name': 'SMCA-DETR',
        'Metadata': {'Training Techniques': ['AdamW', 'Gradient Clip'],
                     'Architecture': ['ResNet', 'Transformer', 'Spatially modulated '
                                      'co-attention']},
        'Paper': {'URL': 'https://arxiv.org/abs/2101.07448',
                  'Title': 'Fast Convergence of DETR with Spatially Modulated Co-Attention'},
        'Code': 'ssga_mmdet/models/detectors/smca_detr.py'},
    'selsa': {
        'Name': 'SELSA',
        'Metadata': {'Training Techniques': ['SGD with Momentum'],
                     'Architecture': ['ResNet', 'Sequence level semantics aggregation']},
        'Paper': {'URL': 'https://arxiv.org/abs/1907.06390',
                  'Title': 'Sequence Level Semantics Aggregation for Video Object Detection'},
        'Code': 'ssga_mmdet/models/selsa/selsa_video_detector.py'},
}
# ToyVID configs that tools/toy_vid_study.py scores unchanged: config -> (its key in
# study.json, or None where the study does not record it; [(row, study run, (benchmark json,
# delta: None = the base detector's FPS) or None where not timed, the study.json key of the
# config the row links, or None for the config itself)]). The first row of the config itself
# (None) is the metafile's result.
BASE_ROW = ('base detector alone (frozen in the video model)', 'base', ('benchmark.json', None),
            'base_config')
STUDIED = {
    'configs/ssga/ssga_dino-3scale_r18-tiny_1xb4-300iter_toyvid.py': ('detr_ssga_config', [
        ('DINO alone (frozen in the video model)', 'dino_base', ('benchmark_dino.json', None),
         'detr_base_config'),
        ("DINO alone, through +SSGA's NMS (seed 0's model, no stage; not timed)",
         'dino_base_nms', None, 'detr_ssga_config'),
        ('+SSGA, delta 0.9 (default; finetune seed 0)', 'dino_ssga4_seed0_d0.9',
         ('benchmark_dino.json', 0.9), None),
        ('+SSGA, all 4 stages (finetune seed 0)', 'dino_ssga4_seed0_all',
         ('benchmark_dino.json', 1.0), None)]),
    'configs/ssga/ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py': ('ssga_config', [
        BASE_ROW,
        ('+SSGA, delta 0.9 (default)', 'ssga4_d0.9', ('benchmark.json', 0.9), None),
        ('+SSGA, all 4 stages', 'ssga4_all', ('benchmark.json', 1.0), None)]),
    'configs/selsa/selsa_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py': ('selsa_config', [
        BASE_ROW, ('+SELSA', 'selsa4', ('benchmark_selsa4.json', 1.0), None)]),
}
# (column, leaderboard subset, key; metafile metric name)
METRICS = (('mAP', 'all', 'bbox_mAP', 'box AP'), ('AP50', 'all', 'bbox_mAP_50', 'box AP@0.5'),
           ('AP50 degraded', 'degraded', 'bbox_mAP_50', 'box AP@0.5 (degraded frames)'),
           ('AP50 clean', 'clean', 'bbox_mAP_50', 'box AP@0.5 (clean frames)'),
           ('VID AP50', 'all', 'vid_AP50', 'VID AP@0.5'))
NOT_RELEASED = 'not released'
HEADER = ('# Written by tools/misc/update_model_zoo.py from the configs in this folder and\n'
          '# the ToyVID study; rerun it rather than editing.\n')


class Study:
    """The outputs of ``tools/toy_vid_study.py`` in ``path`` (or none)."""

    def __init__(self, path: str):
        self.path = path
        meta = osp.join(path, 'study.json')
        self.meta = json.load(open(meta)) if osp.isfile(meta) else None

    def leaderboard_path(self, run: str) -> str:
        return osp.join(self.path, 'test', run, 'test.leaderboard.json')

    def covers(self, config: str) -> bool:
        """Whether the study scored every run of a ``STUDIED`` config (an older study may
        lack a run added since)."""
        if self.meta is None or config not in STUDIED:
            return False
        key, runs = STUDIED[config]
        if key is not None and key not in self.meta:  # a study made without its part
            return False
        if key is not None and self.meta.get(key) != config:
            raise ValueError(f'{osp.join(self.path, "study.json")}: {key} is '
                             f'{self.meta.get(key)!r}, tools/misc/update_model_zoo.py expects '
                             f'{config!r}; update its STUDIED table')
        return all(osp.isfile(self.leaderboard_path(run)) for _, run, _, _ in runs)

    def metrics(self, run: str) -> list:
        """Percent, one decimal, in ``METRICS`` order (None where undefined)."""
        with open(self.leaderboard_path(run)) as f:
            subsets = json.load(f)['subsets']
        values = [subsets.get(subset, {}).get(key) for _, subset, key, _ in METRICS]
        return [None if v is None else round(100 * v, 1) for v in values]

    def stages(self, run: str):
        path = osp.join(self.path, 'test', run, 'stages_used_test.json')
        return round(json.load(open(path))['mean'], 2) if osp.isfile(path) else None

    def fps(self, benchmark: str, delta):
        """FPS from ``benchmark.py --out-json``: the base detector's (delta None) or the video
        model's at ``delta``; None when not timed."""
        path = osp.join(self.path, benchmark)
        if not osp.isfile(path):
            return None
        bench = json.load(open(path))
        if delta is None:
            return round(bench['base_fps'], 1)
        return next((round(r['fps'], 1) for r in bench['rows'] if r['delta'] == delta), None)


def folder_configs(root: str, folder: str) -> list:
    """Config paths (relative to ``root``) in ``configs/<folder>``, in name order."""
    path = osp.join(root, 'configs', folder)
    if not osp.isdir(path):
        return []
    return [f'configs/{folder}/{f}' for f in sorted(os.listdir(path)) if f.endswith('.py')]


def describe(config: str) -> dict:
    """What a config's name says (mmdet's convention, e.g. ``8xb1-7e``: 8 GPUs x batch 1, 7
    epochs; tests/test_model_zoo.py checks the length against the config's train loop)."""
    stem = osp.splitext(osp.basename(config))[0]
    parts = stem.split('_')
    dataset = parts[-1]
    if dataset not in DATASETS:
        raise ValueError(f'{config}: dataset suffix {dataset!r} unknown to '
                         f'tools/misc/update_model_zoo.py (DATASETS: {", ".join(DATASETS)})')
    schedule = next((p for p in parts if re.match(r'\d+xb\d+', p)), '')
    components = [p for p in parts[:-1] if p != schedule]
    length = re.search(r'-(\d+)(e|iter)\b', schedule)
    length = ({('Epochs' if length[2] == 'e' else 'Iterations'): int(length[1])}
              if length else {})
    return dict(name=stem, dataset=dataset, components=' '.join(components),
                schedule=schedule, length=length)


def cell(value, digits: int = 1) -> str:
    return '-' if value is None else f'{value:.{digits}f}'


def link(config: str, folder: str) -> str:
    rel = osp.relpath(config, f'configs/{folder}')
    return f'[config]({rel})'


def toyvid_table(models: list, folder: str, study: Study, unseen: bool = False) -> str:
    """One row per study run of a studied config; a config without figures gets one row
    that says why, its metric cells left empty. ``unseen``: docs/results_unseen.md exists
    (the table points to it)."""
    header = (['model', 'schedule'] + [m[0] for m in METRICS] +
              ['mean stages', 'FPS', 'config'])
    rows, measured, unstudied = [], False, False
    for model in models:
        if not study.covers(model['config']):
            unstudied |= model['config'] not in STUDIED
            why = ('not part of `make study`' if model['config'] not in STUDIED
                   else 'not measured yet: run `make study`')
            rows.append([model['components'], model['schedule'], why] +
                        [''] * (len(header) - 4) + [link(model['config'], folder)])
            continue
        measured = True
        for label, run, timing, config_key in STUDIED[model['config']][1]:
            config = study.meta[config_key] if config_key else model['config']
            rows.append([label, '-' if config_key else model['schedule']] +
                        [cell(v) for v in study.metrics(run)] +
                        [cell(study.stages(run), 2), cell(study.fps(*timing) if timing else None),
                         link(config, folder)])
    if not rows:
        return 'No ToyVID config in this folder yet.'
    out = ['| ' + ' | '.join(header) + ' |', '|' + ' :-: |' * len(header)]
    out += ['| ' + ' | '.join(row) + ' |' for row in rows]
    if measured:
        out += ['', f'Measured by `make study` on {study.meta["device"]}, ToyVID val: COCO '
                'metrics in percent, degraded / clean = frames by their `degraded` flag, FPS '
                'at batch 1 online with data loading excluded. No weights are released: the '
                'study trains them.']
        seeds = study.meta.get('data_seeds') or [0]
        out += ['', f'These rows are one generated dataset (ToyVID seed {seeds[0]}); the '
                f'headline on every dataset the study generated ({len(seeds)}), with its mean '
                f'and spread, is in [docs/results.md](../../docs/results.md)'
                + ('; the same headline on data seeds no setting was chosen on, in '
                   '[docs/results_unseen.md](../../docs/results_unseen.md).' if unseen else '.')]
    if unstudied:
        out += ['', 'A config outside `make study` is measured with `tools/train.py` and '
                '`tools/test.py` on ToyVID.']
    return '\n'.join(out)


def other_table(models: list, folder: str) -> str:
    if not models:
        return 'No config for this dataset in this folder yet.'
    out = ['| model | schedule | results | config | download |', '| :-: | :-: | :-: | :-: | :-: |']
    out += [f'| {m["components"]} | {m["schedule"]} | not trained here | '
            f'{link(m["config"], folder)} | {NOT_RELEASED} |' for m in models]
    return '\n'.join(out)


def replace_block(text: str, key: str, body: str, readme: str) -> str:
    start, end = f'<!-- model-zoo:{key} -->', f'<!-- /model-zoo:{key} -->'
    if start not in text or end not in text:
        raise ValueError(f'{readme}: no {start} ... {end} block for the {key} configs')
    head, rest = text.split(start, 1)
    return f'{head}{start}\n\n{body}\n\n{end}{rest.split(end, 1)[1]}'


def update_folder(root: str, folder: str, study: Study) -> None:
    models = []
    for config in folder_configs(root, folder):
        models.append(dict(describe(config), config=config))
    readme = osp.join(root, 'configs', folder, 'README.md')
    if not osp.isfile(readme):
        raise FileNotFoundError(f'{readme} missing (the model-zoo page of configs/{folder})')
    text = open(readme).read()
    unseen = osp.isfile(osp.join(root, 'docs', 'results_unseen.md'))
    for key in DATASETS:
        chosen = [m for m in models if m['dataset'] == key]
        marked = f'<!-- model-zoo:{key} -->' in text
        if chosen or marked:
            body = (toyvid_table(chosen, folder, study, unseen) if key == 'toyvid'
                    else other_table(chosen, folder))
            text = replace_block(text, key, body, readme)
    with open(readme, 'w') as f:
        f.write(text)
    with open(osp.join(root, 'configs', folder, 'metafile.yml'), 'w') as f:
        f.write(HEADER + yaml.safe_dump(metafile(folder, models, study), sort_keys=False,
                                        width=100))


def metafile(folder: str, models: list, study: Study) -> dict:
    info = COLLECTIONS[folder]
    data = ', '.join(sorted({DATASETS[m['dataset']][1] for m in models}))
    collection = {
        'Name': info['Name'],
        'Metadata': dict({'Training Data': data} if data else {}, **info['Metadata']),
        'Paper': info['Paper'], 'README': f'configs/{folder}/README.md',
        'Code': {'URL': info['Code'], 'Version': f'v{__version__}'}}
    entries = []
    for m in models:
        entry = {'Name': m['name'], 'In Collection': info['Name'], 'Config': m['config'],
                 'Metadata': dict({'Training Data': DATASETS[m['dataset']][1]}, **m['length'])}
        if study.covers(m['config']):
            # the first row of the model itself (not one linking its base's config)
            run = next(r for _, r, _, key in STUDIED[m['config']][1] if key is None)
            entry['Results'] = [{
                'Task': DATASETS[m['dataset']][2], 'Dataset': DATASETS[m['dataset']][0],
                'Metrics': {name: v for (*_, name), v in zip(METRICS, study.metrics(run))
                            if v is not None}}]
        entry['Weights'] = NOT_RELEASED
        entries.append(entry)
    return {'Collections': [collection], 'Models': entries}


def write_results_page(study: Study, path: str, source: str = 'make study') -> bool:
    """A docs page: the study's report (tables and text; its plots stay in the study
    directory) under a header naming where it came from (``source``, how it was run).
    False when there is no report."""
    report = osp.join(study.path, 'report.md')
    if not osp.isfile(report):
        return False
    with open(report) as f:
        lines = [line for line in f.read().splitlines() if not line.startswith('![')]
    os.makedirs(osp.dirname(path), exist_ok=True)
    with open(path, 'w') as f:
        f.write(f'<!-- Written by tools/misc/update_model_zoo.py from the ToyVID study\'s '
                f'report.md ({source}); rerun it rather than editing. -->\n\n')
        f.write('\n'.join(lines).rstrip() + '\n')
    return True


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--study', default='work_dirs/toy_study',
                        help='the --work-dir of tools/toy_vid_study.py')
    parser.add_argument('--root', default=ROOT, help='the checkout whose configs/ to update')
    parser.add_argument('--unseen-study',
                        help='the --work-dir of a study run with other --data-seeds: its '
                             'report becomes docs/results_unseen.md')
    args = parser.parse_args(argv)
    study = Study(args.study)
    page = osp.join(args.root, 'docs', 'results.md')
    if write_results_page(study, page):
        print(f'updated {page} from {osp.join(args.study, "report.md")}')
    if args.unseen_study:  # before the folders: their tables point to the page
        unseen = Study(args.unseen_study)
        meta = unseen.meta or {}
        seeds = ' '.join(str(s) for s in meta.get('data_seeds', [])) or '?'
        source = f'tools/toy_vid_study.py --data-seeds {seeds}'
        if meta.get('num_frames'):  # recorded since the study took --num-frames
            source += ' --num-frames ' + ' '.join(
                str(meta['num_frames'][str(s)]) for s in meta['data_seeds'])
        if len(meta.get('train_seeds') or [0]) > 1:
            source += ' --train-seeds ' + ' '.join(map(str, meta['train_seeds']))
        page = osp.join(args.root, 'docs', 'results_unseen.md')
        if not write_results_page(unseen, page, source):
            raise SystemExit(f'--unseen-study: no report.md in {args.unseen_study}')
        print(f'updated {page} from {osp.join(args.unseen_study, "report.md")}')
    for folder in COLLECTIONS:
        update_folder(args.root, folder, study)
        print(f'updated configs/{folder}/README.md and metafile.yml'
              + ('' if study.meta else f' (no study in {args.study}: ToyVID not measured)'))


if __name__ == '__main__':
    main()
