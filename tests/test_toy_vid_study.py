"""The ToyVID study's plan and report: every run the report reads is one the study scores, the
ablation variants really change the trained model, and the report's figures and target
verdicts are computed from the runs' own files (hand-made here)."""
import argparse
import json
import os.path as osp
import sys
from pathlib import Path

import pytest
from mmengine.config import Config, DictAction

sys.path.insert(0, str(Path(__file__).parent))
from tool_loading import REPO, load_tool  # noqa: E402

study = load_tool('tools/toy_vid_study.py')
report = load_tool('tools/analysis_tools/toy_vid_report.py')


def ssga_cfg(options, config=study.SSGA_CFG):
    """The SSGA config as tools/train.py sees it with these --cfg-options."""
    cfg = Config.fromfile(str(REPO / config))
    if options:
        parser = argparse.ArgumentParser()
        parser.add_argument('--cfg-options', nargs='+', action=DictAction)
        cfg.merge_from_dict(parser.parse_args(['--cfg-options', *options]).cfg_options)
    return cfg


@pytest.mark.parametrize('num', [1, 2, 3, 8])
def test_stage_variants_change_head_and_sampler_together(num):
    cfg = ssga_cfg(study.stages_options(num))
    head, sample = cfg.model.ssga_head, cfg.train_dataloader.dataset.pipeline[0]
    assert head.num_stages == num == len(head.glimpse_scales) == sample.num_ref_frames
    assert len(cfg.model.adapter.stage_iou_thrs) == num
    assert sample.type == 'PastRefFrameSample' and sample.frame_range >= num


def test_order_and_roi_variants():
    cfg = ssga_cfg(study.order_options('ascending'))
    assert cfg.model.stage_order == 'ascending'
    assert cfg.train_dataloader.dataset.pipeline[0].order == 'ascending'
    glimpse = ssga_cfg(study.VARIANTS['glimpse'][1], study.variant_config('glimpse'))
    assert glimpse.model.ssga_head.roi_source == 'glimpse'
    assert ssga_cfg([]).model.ssga_head.roi_source == 'matched'


@pytest.mark.parametrize('name', list(study.VARIANTS))
def test_every_variant_builds_the_head_it_names(name):
    """Each variant's options on its own config give a head that builds (an RoI option on
    the shipped config, which reads no RoI, would not merge or not build)."""
    import ssga_mmdet  # noqa: F401  (registers the head)
    from mmdet.registry import MODELS
    cfg = ssga_cfg(study.VARIANTS[name][1], study.variant_config(name)).model.ssga_head
    head = MODELS.build(dict(type='StepwiseGLAHead', embed_dims=1024, cls_out_channels=4,
                             **cfg))
    assert head.num_stages == len(head.stages)
    reads_rois = study.variant_config(name) == study.ROIS_CFG
    assert (head.roi_extractor is not None) == reads_rois
    assert reads_rois or head.local_features == 'neighbour_embeds'


def test_memory_variant_is_the_shipped_model_with_every_box_re_embedded():
    shipped, every = ssga_cfg([]).model.adapter, ssga_cfg(
        study.VARIANTS['memory_regressed'][1]).model.adapter
    assert (shipped.memory_boxes, shipped.reembed_objects) == ('proposals_and_best', 20)
    assert (every.memory_boxes, every.reembed_objects) == ('regressed', None)
    assert {k: v for k, v in every.items() if k not in ('memory_boxes', 'reembed_objects')} \
        == {k: v for k, v in shipped.items() if k not in ('memory_boxes', 'reembed_objects')}


def test_ungated_variant_is_the_shipped_model_reading_every_match():
    shipped, ungated = ssga_cfg([]).model.ssga_head, ssga_cfg(
        study.VARIANTS['ungated_match'][1]).model.ssga_head
    assert shipped.confident_matches_only is True and ungated.confident_matches_only is False
    assert {k: v for k, v in ungated.items() if k != 'confident_matches_only'} \
        == {k: v for k, v in shipped.items() if k != 'confident_matches_only'}


def test_single_frame_videos(tmp_path):
    src = dict(videos=[dict(id=1, name='v')], categories=[],
               images=[dict(id=i, video_id=1, frame_id=i - 10, file_name=f'{i}.jpg')
                       for i in (10, 11, 12)], annotations=[])
    (tmp_path / 'a.json').write_text(json.dumps(src))
    study.write_single_frame_videos(str(tmp_path / 'a.json'), str(tmp_path / 'b.json'))
    out = json.loads((tmp_path / 'b.json').read_text())
    assert [(im['video_id'], im['frame_id']) for im in out['images']] == [(10, 0), (11, 0),
                                                                         (12, 0)]
    assert sorted(v['id'] for v in out['videos']) == [10, 11, 12]


def bench_row(delta: float, stages: float, ratio: float, matched=None) -> dict:
    """A row of ``benchmark.py --out-json`` with the base at 20 FPS."""
    return dict(delta=delta, stages=stages, seconds=0.05 * ratio, fps=20 / ratio,
                latency_ratio=ratio, matched_latency_ratio=matched)


def fake_study(root: Path, degraded_ap50: dict, clean_ap50: dict, maps: dict, stages: dict):
    """A study dir whose runs have the given AP50 (degraded/clean, %) and mAP (all, %)."""
    fake_runs(root, [run for run, _, _, _ in study.evaluations()], degraded_ap50, clean_ap50,
              maps, stages)
    rows = [bench_row(d, 4 - i, 2.0 * (1 + i)) for i, d in enumerate([1.0, 0.9, 0.8, 0.7, 0.5])]
    (root / 'benchmark.json').write_text(json.dumps(dict(device='cpu', base_fps=20.0,
                                                         rows=rows)))


def test_report_targets_from_the_runs(tmp_path):
    fake_study(tmp_path, degraded_ap50={'base': 20.0, 'ssga4_all': 25.5, 'ssga4_d0.9': 24.0},
               clean_ap50={'base': 40.0, 'ssga4_all': 39.6, 'ssga4_d0.9': 39.0},
               maps={'ssga4_all': 30.0, 'ssga4_d0.9': 29.8}, stages={'ssga4_d0.9': 2.5})
    verdicts = report.targets(report.Runs(str(tmp_path)))
    assert [(m, ok) for _, m, ok in verdicts] == [
        ('+4.0', False), ('-1.0', False),  # delta 0.9: gain 4.0 < 5, clean loss 1.0 > 0.5
        ('+5.5', True), ('-0.4', True),  # all stages
        ('99.3% with 2.50 stages', True)]  # 29.8 / 30.0


def test_dynamic_stop_target_needs_fewer_stages(tmp_path):
    fake_study(tmp_path, {}, {}, maps={'ssga4_all': 30.0, 'ssga4_d0.9': 30.0},
               stages={'ssga4_d0.9': 4.0})
    assert report.targets(report.Runs(str(tmp_path)))[-1][2] is False


def test_report_tables_and_plots(tmp_path):
    fake_study(tmp_path, degraded_ap50={'base': 20.0, 'ssga4_d0.9': 26.0}, clean_ap50={},
               maps={'ssga1_all': 21.0, 'ssga8_all': 23.0}, stages={'ssga4_d0.7': 1.25})
    text = Path(report.write_report(str(tmp_path))).read_text()
    assert '| +SSGA delta 0.9 - base |' in text
    line = next(x for x in text.splitlines() if x.startswith('| +SSGA delta 0.9 - base |'))
    assert line.split(' | ')[5] == '+6.0'  # AP50 degraded column: 26.0 - 20.0
    assert '| 8 | 23.0 |' in text and '| 1 | 21.0 |' in text  # frames table, mAP
    assert '| 0.7 | 20.0 | 40.0 | 30.0 | 1.25 |' in text  # delta table: mAP, AP50, stages
    assert '| 0.8 | 20.0 | 40.0 | 30.0 | 4.00 | 0.17 |' in text  # FPS (10 / 3) / base 20
    for png in ('main_ap50', 'frames', 'reconfig', 'order', 'delta'):
        assert (tmp_path / f'{png}.png').stat().st_size > 1000


def test_missing_metric_names_the_file(tmp_path):
    work = tmp_path / 'test' / 'base'
    work.mkdir(parents=True)
    (work / 'test.leaderboard.json').write_text(json.dumps(dict(subsets={'all': {}})))
    with pytest.raises(KeyError, match='base/test.leaderboard.json: no bbox_mAP_50 on the '
                                       "'degraded' frames"):
        report.Runs(str(tmp_path)).metric('base', 'bbox_mAP_50', 'degraded')


def fake_runs(root: Path, runs, degraded: dict, clean: dict, maps: dict, stages: dict):
    """Leaderboard and stages files of ``runs`` under ``root/test``: AP50 degraded / clean and
    mAP all (percent) as given, 30 / 40 / 20 otherwise."""
    for run in runs:
        work = root / 'test' / run
        work.mkdir(parents=True, exist_ok=True)
        m = maps.get(run, 20.0) / 100
        subsets = {s: dict(bbox_mAP=m, bbox_mAP_50=2 * m, bbox_mAP_75=m / 2)
                   for s in report.SUBSETS}
        subsets['degraded']['bbox_mAP_50'] = degraded.get(run, 30.0) / 100
        subsets['clean']['bbox_mAP_50'] = clean.get(run, 40.0) / 100
        (work / 'test.leaderboard.json').write_text(json.dumps(dict(subsets=subsets)))
        if run != 'base':
            (work / 'stages_used_test.json').write_text(
                json.dumps(dict(mean=stages.get(run, 4.0))))


def test_headline_over_datasets_reports_each_mean_spread_and_targets(tmp_path):
    headline = [run for run, _, _, _ in study.HEADLINE]
    datasets = {'0': '.', '1': 'data_seed1'}
    # dataset 0: +8 degraded over the base, +6 of it from the past frames, which cost clean
    # frames 2 points; dataset 1: +5 / +2, the past frames +1 on clean frames
    fake_runs(tmp_path, headline, {'base': 10.0, 'ssga4_all': 18.0, 'ssga4_single': 12.0},
              {'base': 40.0, 'ssga4_all': 41.0, 'ssga4_single': 43.0},
              {'ssga4_all': 20.0, 'ssga4_d0.9': 19.9}, {'ssga4_d0.9': 3.0})
    fake_runs(tmp_path / 'data_seed1', headline,
              {'base': 20.0, 'ssga4_all': 25.0, 'ssga4_single': 23.0},
              {'base': 40.0, 'ssga4_all': 39.0, 'ssga4_single': 38.0},
              {'ssga4_all': 20.0, 'ssga4_d0.9': 19.6}, {'ssga4_d0.9': 2.0})
    lines, stats = report.datasets_section(str(tmp_path), dict(datasets=datasets))
    text = '\n'.join(lines)
    assert '| 0 | 10.0 | 18.0 | +8.0 | +1.0 | +0.0 | +6.0 | -2.0 | +2.0 | 99.5% | 3.00 |' in text
    assert '| 1 | 20.0 | 25.0 | +5.0 | -1.0 | +0.0 | +2.0 | +1.0 | +3.0 | 98.0% | 2.00 |' in text
    assert '| mean | 15.0 | 21.5 | +6.5 | +0.0 | +0.0 | +4.0 | -0.5 | +2.5 | 98.8% | 2.50 |' in text
    assert stats['gain_degraded'][1] == pytest.approx(2.1213, abs=1e-3)  # std of 8 and 5
    verdicts = [row for row in text.splitlines() if row.startswith('| past frames') or
                row.startswith('| +SSGA - base') or row.startswith('| delta 0.9 keeps')]
    assert [row.rsplit('|', 2)[-2].strip() for row in verdicts] == ['NO', 'NO', 'NO', 'NO']
    assert '+4.0 (lowest +2.0)' in verdicts[0] and '+0.0 (lowest -1.0)' in verdicts[2]


def test_training_seeds_give_rows_per_seed_and_the_targets_read_each_datasets_mean(tmp_path):
    """With --train-seeds a dataset's trainings are repeated: a row per training, and its
    "each dataset" target is judged on its mean over them, not on its luckiest or unluckiest
    base."""
    headline = [run for run, _, _, _ in study.HEADLINE]
    # dataset 0: clean -2.0 with training seed 0, +1.0 with seed 1 (mean -0.5); dataset 1:
    # +3.0 and +2.0; degraded +8 / +6 on 0, +5 / +7 on 1
    for root, degraded, clean in (('.', 18.0, 38.0), ('train_seed1', 16.0, 41.0),
                                  ('data_seed1', 15.0, 43.0),
                                  ('data_seed1/train_seed1', 17.0, 42.0)):
        fake_runs(tmp_path / root, headline, {'base': 10.0, 'ssga4_all': degraded,
                                              'ssga4_single': 10.0},
                  {'base': 40.0, 'ssga4_all': clean}, {}, {})
    meta = dict(datasets={'0': '.', '1': 'data_seed1'}, train_seeds=[0, 1],
                train_seed_dirs={'0': {'1': 'train_seed1'}, '1': {'1': 'data_seed1/train_seed1'}},
                num_frames={'0': 20, '1': 12})
    lines, stats = report.datasets_section(str(tmp_path), meta)
    text = '\n'.join(lines)
    per_run, per_dataset = text.split('Per dataset, the mean over its training seeds:')
    for row in ('| 0 (20-frame videos) | 10.0 | 18.0 | +8.0 | -2.0 |',
                '| 0 (20-frame videos), training seed 1 | 10.0 | 16.0 | +6.0 | +1.0 |',
                '| 1 (12-frame videos), training seed 1 | 10.0 | 17.0 | +7.0 | +2.0 |'):
        assert row in per_run
    assert '| 0 (20-frame videos) | 10.0 | 17.0 | +7.0 | -0.5 |' in per_dataset
    assert '| 1 (12-frame videos) | 10.0 | 16.0 | +6.0 | +2.5 |' in per_dataset
    assert stats['gain_clean'][0] == pytest.approx(1.0)  # the mean of -0.5 and +2.5
    clean = next(r for r in per_dataset.splitlines() if r.startswith('| +SSGA - base, AP50 clean'))
    assert '+1.0 (lowest -0.5)' in clean and clean.rsplit('|', 2)[-2].strip() == 'yes'
    assert 'training seeds 0, 1' in text


def test_quick_study_report_has_the_headline_and_says_what_did_not_run(tmp_path):
    fake_runs(tmp_path, [run for run, _, _, _ in study.HEADLINE],
              {'base': 10.0, 'ssga4_all': 18.0}, {}, {}, {})
    (tmp_path / 'study.json').write_text(json.dumps(dict(
        device='cpu', minutes=20.0, skipped_steps=[], command='python x', ssga_config='c',
        data_seeds=[0], parts=['headline'], datasets={'0': '.'})))
    text = Path(report.write_report(str(tmp_path))).read_text()
    assert '## Headline on every generated dataset' in text
    assert 'sections 2-6) were not part of this study' in text and '## 2.' not in text


def leave_step_outputs(name: str, cmd: list) -> None:
    """What a study step leaves behind, for a study whose tools are replaced by a recorder: a
    training its checkpoint pointer, a scoring its leaderboard, a benchmark its json, the
    generator a val json of its seed."""
    if name.startswith('train_'):
        work = Path(cmd[cmd.index('--work-dir') + 1])
        work.mkdir(parents=True, exist_ok=True)
        (work / 'last_checkpoint').write_text(str(work / 'ckpt.pth'))
    elif name.startswith('test_'):
        work = Path(cmd[cmd.index('--work-dir') + 1])
        fake_runs(work.parent.parent, [work.name], {}, {}, {}, {})
    elif '--out-json' in cmd:
        rows = [bench_row(d, 4.0, 2.0) for d in (1.0, 0.9)]
        Path(cmd[cmd.index('--out-json') + 1]).write_text(
            json.dumps(dict(device='cpu', base_fps=20.0, rows=rows)))
    elif name == 'make_toy_vid':
        ann = Path(cmd[2]) / 'annotations'
        ann.mkdir(parents=True)
        (ann / 'toy_vid_val.json').write_text(json.dumps(dict(
            info=dict(seed=int(cmd[cmd.index('--seed') + 1]),
                      num_frames=int(cmd[cmd.index('--num-frames') + 1])),
            images=[], videos=[])))


@pytest.mark.parametrize('jobs', ['1', '2'])
def test_study_plan_trains_each_base_once_before_its_variants(tmp_path, monkeypatch, jobs):
    """The orchestration with the tools replaced by a recorder that writes what each step
    leaves behind: every dataset is generated with its own seed, its base trained once and
    before the SSGA finetune that loads it (every base submitted before any chain, which
    would hold a worker waiting for its base), the headline scored on every dataset and the
    ablations only on the first."""
    calls, used_threads = [], {}

    def fake_run(self, name, cmd, threads):
        calls.append((self.data_seed, name, cmd))
        used_threads[name] = threads
        leave_step_outputs(name, cmd)
        if name == 'report':
            report.write_report(cmd[-1])

    monkeypatch.setattr(study.Study, 'run', fake_run)
    args = study.parse_args(['--work-dir', str(tmp_path / 'w'), '--data', str(tmp_path / 'd'),
                             '--data-seeds', '3', '4', '--num-frames', '20', '12',
                             '--parts', 'headline', '--jobs', jobs])
    study.main(args)
    trainings = [(s, n) for s, n, _ in calls if n.startswith('train_')]
    if jobs == '1':  # one worker runs the jobs in the order they were submitted
        assert trainings[:2] == [(3, 'train_base'), (4, 'train_base')]  # no chain waits
    seeds = {(s, c[c.index('--seed') + 1], c[c.index('--num-frames') + 1], c[2])
             for s, n, c in calls if n == 'make_toy_vid'}
    assert seeds == {(3, '3', '20', str(tmp_path / 'd')), (4, '4', '12', str(tmp_path / 'd_seed4'))}
    for seed in (3, 4):
        names = [n for s, n, _ in calls if s == seed]
        assert names.count('train_base') == 1 and names.count('train_ssga4') == 1
        assert names.index('train_base') < names.index('train_ssga4')
        assert {n for n in names if n.startswith('test_')} == {
            f'test_{run}' for run, _, _, _ in study.HEADLINE}
    ssga = next(c for s, n, c in calls if s == 4 and n == 'train_ssga4')
    assert f'load_from={tmp_path}/w/data_seed4/base/ckpt.pth' in ssga
    meta = json.loads((tmp_path / 'w' / 'study.json').read_text())
    assert meta['datasets'] == {'3': '.', '4': 'data_seed4'} and meta['parts'] == ['headline']
    assert meta['num_frames'] == {'3': 20, '4': 12}
    assert '| 4 (12-frame videos) |' in (tmp_path / 'w' / 'report.md').read_text()
    assert used_threads['train_base'] == 1  # two bases train at once, one per worker (or
    # one worker for both)
    finetune = used_threads['train_ssga4']
    assert meta['training_threads'] == {'base': 1, 'ssga4': finetune, 'data_seed4/base': 1,
                                        'data_seed4/ssga4': finetune}


def test_further_training_seeds_train_and_score_the_headline_once_more(tmp_path, monkeypatch):
    """--train-seeds 0 1: each dataset's base and finetune once more with randomness.seed=1,
    in its own folder, the finetune on that seed's base; seed 0 keeps the configs' own seed
    (its runs are the ones a study without the flag made)."""
    calls = []

    def fake_run(self, name, cmd, threads):
        calls.append((self.out, name, cmd))
        leave_step_outputs(name, cmd)
        if name == 'report':
            report.write_report(cmd[-1])

    monkeypatch.setattr(study.Study, 'run', fake_run)
    work = tmp_path / 'w'
    study.main(study.parse_args(['--work-dir', str(work), '--data', str(tmp_path / 'd'),
                                 '--data-seeds', '3', '4', '--train-seeds', '0', '1',
                                 '--parts', 'headline', '--jobs', '2']))
    trainings = {(osp.relpath(out, work), n): c for out, n, c in calls if n.startswith('train_')}
    assert set(trainings) == {(d, f'train_{v}') for d in ('.', 'train_seed1', 'data_seed4',
                                                          'data_seed4/train_seed1')
                              for v in ('base', 'ssga4')}
    for (folder, _), cmd in trainings.items():
        assert ('randomness.seed=1' in cmd) == folder.endswith('train_seed1')
    assert (f'load_from={work}/data_seed4/train_seed1/base/ckpt.pth'
            in trainings[('data_seed4/train_seed1', 'train_ssga4')])
    scored = {osp.relpath(out, work) for out, n, _ in calls if n == 'test_ssga4_all'}
    assert scored == {'.', 'train_seed1', 'data_seed4', 'data_seed4/train_seed1'}
    assert sum(n == 'make_toy_vid' for _, n, _ in calls) == 2  # one dataset, one folder
    meta = json.loads((work / 'study.json').read_text())
    assert meta['datasets'] == {'3': '.', '4': 'data_seed4'} and meta['train_seeds'] == [0, 1]
    assert meta['train_seed_dirs'] == {'3': {'1': 'train_seed1'},
                                       '4': {'1': 'data_seed4/train_seed1'}}
    assert 'data_seed4/train_seed1/ssga4' in meta['training_threads']
    assert '| 4 (20-frame videos), training seed 1 |' in (work / 'report.md').read_text()
    with pytest.raises(SystemExit):
        study.parse_args(['--train-seeds', '1'])  # seed 0's runs are every part's


def test_memory_part_trains_and_scores_the_other_memory_on_every_dataset(tmp_path,
                                                                       monkeypatch):
    calls = []
    monkeypatch.setattr(study.Study, '_train',
                        lambda self, variant, threads: calls.append((self.data_seed, variant)))
    monkeypatch.setattr(study.Study, 'test', lambda self, run, *args, threads:
                        calls.append((self.data_seed, run)))
    benched = []
    monkeypatch.setattr(study.Study, 'run', lambda self, name, cmd, threads:
                        benched.append((name, cmd, threads)))
    for seed, parts in ((0, ['headline', 'memory']), (1, ['headline', 'memory']),
                        (2, ['headline'])):
        one = study.Study(str(tmp_path / str(seed)), str(tmp_path / 'd'), seed, parts)
        for job in one.jobs():
            job()
    for seed in (0, 1):
        assert (seed, 'memory_regressed') in calls and (seed, 'memory_regressed_all') in calls
    assert not any(seed == 2 and 'memory' in what for seed, what in calls)
    one = study.Study(str(tmp_path / 'b'), str(tmp_path / 'd'), 0, ['headline', 'memory'])
    monkeypatch.setattr(study.Study, 'checkpoint', lambda self, variant: f'{variant}.pth')
    one.after_jobs()
    name, cmd, threads = next(b for b in benched if b[0] == 'benchmark_memory_regressed')
    assert 'memory_regressed.pth' in cmd and 'model.adapter.memory_boxes=regressed' in cmd
    assert cmd[cmd.index('--deltas') + 1:cmd.index('--deltas') + 3] == ['1.0', '-1.0']
    assert threads == 1


def test_memory_section_compares_the_memories_per_dataset_and_their_latency(tmp_path):
    runs = ['ssga4_all', 'memory_regressed_all']
    fake_runs(tmp_path, runs, {'ssga4_all': 31.0, 'memory_regressed_all': 32.0},
              {'ssga4_all': 41.0, 'memory_regressed_all': 40.0}, {}, {})
    fake_runs(tmp_path / 'data_seed1', runs, {'ssga4_all': 40.0, 'memory_regressed_all': 39.0},
              {'ssga4_all': 49.0, 'memory_regressed_all': 48.0}, {}, {})
    meta = dict(datasets={'0': '.', '1': 'data_seed1'})
    for name, ratios in (('benchmark.json', (1.4, 1.2)),
                         ('benchmark_memory_regressed.json', (1.5, 1.25))):
        (tmp_path / name).write_text(json.dumps(dict(device='CPU X', base_fps=20.0, rows=[
            bench_row(1.0, 4.0, ratios[0]), bench_row(-1.0, 1.0, ratios[1])])))
    text = '\n'.join(report.memory_section(str(tmp_path), meta))
    # AP50 degraded shipped / every B_0 / difference, then clean, then all (40.0 each)
    assert '| 0 | 31.0 | 32.0 | -1.0 | 41.0 | 40.0 | +1.0 | 40.0 | 40.0 | +0.0 |' in text
    assert '| 1 | 40.0 | 39.0 | +1.0 | 49.0 | 48.0 | +1.0 |' in text
    assert '| mean | 35.5 | 35.5 | +0.0 | 45.0 | 44.0 | +1.0 |' in text
    assert '| std of the difference |  |  | 1.4 |  |  | 0.0 |' in text
    assert ('on CPU X): shipped 1.40x with 4 stages, 1.20x with the first stage alone; '
            'every B_0 1.50x with 4 stages, 1.25x with the first stage alone.') in text
    assert "each of a frame's N proposals" in text  # no config dump: no figure made up
    # the prose names the memory sizes the trained model's dumped config has
    (tmp_path / 'ssga4').mkdir()
    (tmp_path / 'ssga4' / 'ssga_x.py').write_text(
        "model = dict(adapter=dict(num_objects=60, reembed_objects=7))\n")
    text = '\n'.join(report.memory_section(str(tmp_path), meta))
    assert ("each of a frame's 60 proposals" in text and 'its 7 best-scoring objects' in text
            and 'a box-head pass on 60 RoIs per frame instead of 7' in text)
    (tmp_path / 'data_seed1' / 'test' / 'memory_regressed_all' / 'test.leaderboard.json').unlink()
    assert report.memory_section(str(tmp_path), meta) == []


def test_temperature_section_compares_the_shipped_scoring_with_t1_per_dataset(tmp_path):
    runs = ['base', 'ssga4_all', 'ssga4_t1']
    fake_runs(tmp_path, runs, {'base': 20.0, 'ssga4_all': 33.0, 'ssga4_t1': 32.0},
              {'base': 41.0, 'ssga4_all': 42.0, 'ssga4_t1': 39.5}, {}, {})
    fake_runs(tmp_path / 'data_seed1', runs, {'base': 22.0, 'ssga4_all': 35.0, 'ssga4_t1': 33.0},
              {'base': 45.0, 'ssga4_all': 45.5, 'ssga4_t1': 44.5}, {}, {})
    (tmp_path / 'test' / 'ssga4_all' / 'ssga_x.py').write_text(
        "model = dict(ssga_head=dict(test_cfg=dict(delta=1.0, temperature=2.0)))\n")
    meta = dict(datasets={'0': '.', '1': 'data_seed1'})
    text = '\n'.join(report.temperature_section(str(tmp_path), meta))
    assert 'divided by T = 2.0' in text  # read from the scoring's dumped config
    # degraded shipped / T = 1 / difference, then clean, then all (40.0 each)
    assert '| 0 | 33.0 | 32.0 | +1.0 | 42.0 | 39.5 | +2.5 | 40.0 | 40.0 | +0.0 |' in text
    assert '| mean | 34.0 | 32.5 | +1.5 | 43.8 | 42.0 | +1.8 |' in text
    assert 'degraded / clean per dataset: 0: 20.0 / 41.0; 1: 22.0 / 45.0.' in text
    (tmp_path / 'data_seed1' / 'test' / 'ssga4_t1' / 'test.leaderboard.json').unlink()
    assert report.temperature_section(str(tmp_path), meta) == []


def test_make_study_parts_run_every_training_scoring_and_benchmark(tmp_path, monkeypatch):
    """`make study`'s parts end to end with the tools replaced by a recorder: every SELSA
    and DINO training, the memory variant on every dataset, and each benchmark once."""
    steps = []

    def fake_run(self, name, cmd, threads):
        steps.append(name if self.data_seed == 0 else f'{self.data_seed}/{name}')
        leave_step_outputs(name, cmd)
        if name == 'report':
            Path(cmd[-1], 'report.md').write_text('')

    monkeypatch.setattr(study.Study, 'run', fake_run)
    study.main(study.parse_args(['--work-dir', str(tmp_path / 'w'), '--data', str(tmp_path / 'd'),
                                 '--data-seeds', '0', '1', '--parts', 'headline', 'memory',
                                 'peers', 'detr']))
    for name in ['train_base', 'train_ssga4', 'train_memory_regressed', 'train_selsa4',
                 'train_dino_base', *(f'train_dino_ssga4_seed{s}' for s in
                                      study.DETR_FINETUNE_SEEDS), 'test_memory_regressed_all',
                 'test_selsa4', 'test_dino_ssga4_seed0_all', '1/train_memory_regressed',
                 '1/test_memory_regressed_all', 'benchmark', 'benchmark_memory_regressed',
                 'benchmark_dino', 'benchmark_selsa4', 'report']:
        assert steps.count(name) == 1, name
    assert not any(s.startswith('1/') and ('selsa' in s or 'dino' in s) for s in steps)


def test_data_or_work_dir_of_another_seed_is_refused(tmp_path):
    """A folder that already holds ToyVID is used only if it is of the asked seed, and a work
    dir only for the first dataset it holds the runs of: either would otherwise pass another
    dataset's data or models for this one's."""
    ann = tmp_path / 'd' / 'annotations'
    ann.mkdir(parents=True)
    for info, says in ((dict(seed=0), 'ToyVID of seed 0'), ({}, 'ToyVID of no seed')):
        (ann / 'toy_vid_val.json').write_text(json.dumps(dict(info=info, images=[], videos=[])))
        one = study.Study(str(tmp_path / 'w'), str(tmp_path / 'd'), 5, ['headline'])
        with pytest.raises(ValueError, match=f'toy_vid_val.json: {says}.*data seed 5'):
            one.prepare_data()
    (ann / 'toy_vid_val.json').write_text(json.dumps(dict(
        info=dict(seed=5, num_frames=20), images=[], videos=[])))
    longer = study.Study(str(tmp_path / 'w'), str(tmp_path / 'd'), 5, ['headline'], num_frames=30)
    with pytest.raises(ValueError, match='toy_vid_val.json: ToyVID of 20 frames a video, the '
                                         'study asks for 30'):
        longer.prepare_data()
    (tmp_path / 'w' / 'study.json').write_text(json.dumps(dict(data_seeds=[0, 1, 2])))
    study.check_work_dir(str(tmp_path / 'w'), 0)
    with pytest.raises(ValueError, match='holds the runs of data seed 0'):
        study.check_work_dir(str(tmp_path / 'w'), 5)
    # a study that recorded no length ran the generator's: a seed of it at another length,
    # or at a length it recorded otherwise, would reuse runs on other videos
    study.check_work_dir(str(tmp_path / 'w'), 0, {0: 20, 1: 20, 7: 12})  # 7: a new seed
    with pytest.raises(ValueError, match='data seed 1 on videos of 20 frames.*12 frames'):
        study.check_work_dir(str(tmp_path / 'w'), 0, {0: 20, 1: 12})
    (tmp_path / 'w' / 'study.json').write_text(json.dumps(dict(
        data_seeds=[0, 1], num_frames={'0': 20, '1': 30})))
    study.check_work_dir(str(tmp_path / 'w'), 0, {0: 20, 1: 30})
    with pytest.raises(ValueError, match='data seed 1 on videos of 30 frames'):
        study.check_work_dir(str(tmp_path / 'w'), 0, {1: 20})


def test_video_lengths_one_for_every_dataset_or_one_per_seed():
    """--num-frames: the generator's default length unless given, one length for all data
    seeds or one per seed, and nothing else."""
    import inspect
    from ssga_mmdet.toy_vid import make_toy_vid
    default = inspect.signature(make_toy_vid).parameters['num_frames'].default
    assert study.DEFAULT_NUM_FRAMES == default
    assert study.parse_args(['--data-seeds', '3', '4']).num_frames == [default] * 2
    assert study.parse_args(['--data-seeds', '3', '4', '--num-frames', '12']).num_frames == [12, 12]
    assert study.parse_args(['--data-seeds', '3', '4', '--num-frames', '12', '30']).num_frames == [
        12, 30]
    for bad in (['12', '30', '16'], ['0']):
        with pytest.raises(SystemExit):
            study.parse_args(['--data-seeds', '3', '4', '--num-frames', *bad])


def test_a_single_dataset_trains_its_base_on_every_worker_core(tmp_path, monkeypatch):
    used = {}
    monkeypatch.setattr(study.Study, '_train',
                        lambda self, variant, threads: used.setdefault(variant, threads))
    monkeypatch.setattr(study.Study, 'test', lambda self, *args, threads: None)
    one = study.Study(str(tmp_path), str(tmp_path / 'd'), 0, ['headline'], base_threads=2)
    for job in one.jobs():
        job()
    assert used == {'base': 2, 'ssga4': 1}


def test_speed_section_reads_every_timed_delta_and_judges_the_matched_base():
    bench = dict(device='CPU X', num_frames=10, rows=[
        bench_row(-1.0, 1.0, 1.10, 1.20), bench_row(1.0, 4.0, 1.60, 1.45),
        bench_row(0.9, 3.5, 1.50, 1.40)])
    lines = report.speed_section(bench)
    text = '\n'.join(lines)
    assert 'CPU X' in text
    table_rows = lines[4].splitlines()[2:]
    assert [r.split(' | ')[1] for r in table_rows] == ['4.00', '3.50', '1.00']  # most first
    assert '| 4 stages: latency <= 1.50x the base | 1.450x | yes |' in text  # matched base
    assert '| 1 stage: latency <= 1.15x the base | 1.200x | NO |' in text
    assert text.startswith('### Speed') and 'passes' not in text  # one pass: no median
    repeated = '\n'.join(report.speed_section(dict(bench, repeats=3, rows=[
        bench_row(-1.0, 1.0, 1.10, 1.1504)])))
    assert 'the median of 3 passes over them' in repeated
    # judged on the ratio itself, shown to the digit that decides it
    assert '| 1 stage: latency <= 1.15x the base | 1.150x | NO |' in repeated


def test_the_ablations_train_and_score_every_variant(tmp_path, monkeypatch):
    trained, scored = [], []
    monkeypatch.setattr(study.Study, '_train',
                        lambda self, variant, threads: trained.append(variant))
    monkeypatch.setattr(study.Study, 'test',
                        lambda self, run, variant, *args, threads: scored.append(run))
    full = study.Study(str(tmp_path), str(tmp_path / 'd'), 0, ['headline', 'ablations'])
    for job in full.jobs():
        job()
    assert set(trained) == {'base', *study.VARIANTS}
    assert sorted(scored) == sorted(run for run, _, _, _ in study.evaluations(full.parts))


def test_detr_part_trains_dino_from_the_base_backbone_then_each_finetune(tmp_path, monkeypatch):
    calls = []

    def fake_run(self, name, cmd, threads):
        calls.append((name, cmd, threads))
        work = Path(cmd[cmd.index('--work-dir') + 1])
        if name.startswith('train_'):
            work.mkdir(parents=True, exist_ok=True)
            (work / 'last_checkpoint').write_text(str(work / 'ckpt.pth'))
        else:
            fake_runs(work.parent.parent, [work.name], {}, {}, {}, {})

    monkeypatch.setattr(study.Study, 'run', fake_run)
    one = study.Study(str(tmp_path), str(tmp_path / 'd'), 0, ['headline', 'detr'],
                      base_threads=2)
    study.detr_job(one)
    names = [n for n, _, _ in calls]
    finetunes = [f'train_dino_ssga4_seed{s}' for s in study.DETR_FINETUNE_SEEDS]
    assert names[:2 + len(finetunes)] == ['train_base', 'train_dino_base', *finetunes]
    dino = calls[1][1]
    assert dino[2] == study.DETR_BASE_CFG and calls[1][2] == 2  # the base's cores
    assert f'model.backbone.init_cfg.checkpoint={tmp_path}/base/ckpt.pth' in dino
    for seed, (_, cmd, threads) in zip(study.DETR_FINETUNE_SEEDS, calls[2:]):
        assert cmd[2] == study.DETR_SSGA_CFG and threads == 1
        assert f'randomness.seed={seed}' in cmd
        assert f'load_from={tmp_path}/dino_base/ckpt.pth' in cmd
    scored = {n for n in names if n.startswith('test_')}
    assert scored == {f'test_{run}' for run, _, _, _ in study.detr_runs()}
    single = next(c for n, c, _ in calls if n == 'test_dino_ssga4_seed1_single')
    assert f'test_evaluator.ann_file={tmp_path}/d/annotations/toy_vid_single.json' in single
    assert study.DETR_SSGA_CFG in single and 'model.ssga_head.test_cfg.delta=1.0' in single
    nms = next(c for n, c, _ in calls if n == 'test_dino_base_nms')  # the base, SSGA's NMS
    assert nms[2:4] == [study.DETR_SSGA_CFG, f'{tmp_path}/dino_ssga4_seed0/ckpt.pth']
    assert 'model.ssga_head.test_cfg.max_stages=0' in nms
    study.detr_job(one)  # everything exists now: nothing runs twice
    assert len(calls) == len(names)


def test_detr_datasets_part_runs_dino_on_every_dataset_with_the_first_seed(tmp_path,
                                                                           monkeypatch):
    args = study.parse_args(['--parts', 'detr_datasets'])
    assert args.parts == ('headline', 'detr', 'detr_datasets')
    trained = []
    monkeypatch.setattr(study.Study, 'train_config',
                        lambda self, name, *a: trained.append(name))
    monkeypatch.setattr(study.Study, 'train', lambda self, variant: None)
    monkeypatch.setattr(study.Study, 'score', lambda self, run, *a: None)
    other = study.Study(str(tmp_path), str(tmp_path / 'd'), 1, ['headline', 'detr'],
                        detr_seeds=study.DETR_FINETUNE_SEEDS[:1])
    study.detr_job(other)
    assert trained == ['dino_base', f'dino_ssga4_seed{study.DETR_FINETUNE_SEEDS[0]}']


def test_detr_section_per_finetune_seed_with_targets(tmp_path):
    runs = [run for run, _, _, _ in study.detr_runs()]
    # seed 0: +6 degraded, -1 clean; seed 1: +4, +1; seed 2: +5, +0.5 (the others 30 / 40);
    # the base through SSGA's NMS: 11 / 40.5
    fake_runs(tmp_path, runs,
              {'dino_base': 10.0, 'dino_ssga4_seed0_all': 16.0, 'dino_ssga4_seed1_all': 14.0,
               'dino_ssga4_seed2_all': 15.0, 'dino_ssga4_seed0_single': 12.0,
               'dino_base_nms': 11.0},
              {'dino_base': 40.0, 'dino_ssga4_seed0_all': 39.0, 'dino_ssga4_seed1_all': 41.0,
               'dino_ssga4_seed2_all': 40.5, 'dino_base_nms': 40.5}, {}, {})
    (tmp_path / 'benchmark_dino.json').write_text(json.dumps(dict(
        device='cpu', base_fps=20.0,
        rows=[bench_row(1.0, 4.0, 1.5), bench_row(0.9, 3.0, 1.4), bench_row(-1.0, 1.0, 1.1)])))
    meta = dict(parts=['headline', 'detr'], detr_finetune_seeds=[0, 1, 2],
                detr_base_config='dino.py', detr_ssga_config='ssga_dino.py')
    text = '\n'.join(report.detr_section(report.Runs(str(tmp_path)), str(tmp_path), meta))
    assert '| 0 | 10.0 | 16.0 | +6.0 | -1.0 |' in text and '| +4.0 |' in text  # past: 16 - 12
    assert '| mean | 10.0 | 15.0 | +5.0 | +0.2 |' in text
    assert '| +SSGA - base, AP50 degraded: mean >= +5.0 | +5.0 (lowest +4.0) | yes |' in text
    assert '| +SSGA - base, AP50 clean: mean >= -0.5 | +0.2 (lowest -1.0) | yes |' in text
    assert '4 stages 1.50x, delta 0.9 1.40x, 1 stage 1.10x' in text
    assert ('AP50 all / degraded / clean 40.0 / 11.0 / 40.5; +SSGA (all stages) over it: '
            'degraded +4.0, clean -0.3 (mean)') in text
    assert report.detr_section(report.Runs(str(tmp_path)), str(tmp_path),
                               dict(parts=['headline'])) == []
    (tmp_path / 'test' / 'dino_base' / 'test.leaderboard.json').unlink()
    missing = '\n'.join(report.detr_section(report.Runs(str(tmp_path)), str(tmp_path), meta))
    assert 'Not in this study directory: runs dino_base.' in missing


def test_detr_datasets_section_one_row_per_dataset_with_targets(tmp_path):
    runs = [run for run, _, _, _ in study.detr_runs(study.DETR_FINETUNE_SEEDS[:1])]
    # dataset 0: +7 degraded, +1 clean over the base; dataset 1: +4, -1 (the others 30 / 40)
    fake_runs(tmp_path, runs, {'dino_base': 10.0, 'dino_ssga4_seed0_all': 17.0,
                               'dino_base_nms': 12.0}, {'dino_ssga4_seed0_all': 41.0}, {}, {})
    fake_runs(tmp_path / 'data_seed1', runs, {'dino_base': 20.0, 'dino_ssga4_seed0_all': 24.0},
              {'dino_ssga4_seed0_all': 39.0}, {}, {})
    meta = dict(detr_datasets=['0', '1'], detr_finetune_seeds=[0, 1, 2],
                datasets={'0': '.', '1': 'data_seed1'})
    text = '\n'.join(report.detr_datasets_section(str(tmp_path), meta))
    assert '| 0 | 10.0 | 17.0 | +7.0 | +1.0 |' in text and '| 1 | 20.0 | 24.0 | +4.0 | -1.0 |' in text
    assert '| mean | 15.0 | 20.5 | +5.5 | +0.0 |' in text
    assert '| +SSGA - base, AP50 degraded: mean >= +5.0 | +5.5 (lowest +4.0) | yes |' in text
    assert '| +SSGA - base, AP50 clean: mean >= -0.5 | +0.0 (lowest -1.0) | yes |' in text
    assert 'dataset 0 +5.0 / +1.0, dataset 1 -6.0 / -1.0' in text
    assert report.detr_datasets_section(str(tmp_path), dict(meta, detr_datasets=['0'])) == []
    (tmp_path / 'data_seed1' / 'test' / 'dino_base_nms' / 'test.leaderboard.json').unlink()
    missing = '\n'.join(report.detr_datasets_section(str(tmp_path), meta))
    assert 'dataset 1: runs dino_base_nms.' in missing


def test_a_step_counts_as_reused_only_if_its_output_predates_the_invocation(tmp_path):
    """The report says "reusing N earlier steps": a base the same invocation trained, asked
    for again by the next chain, is not one of them; a checkpoint found on disk is, once."""
    import os
    import time
    earlier = tmp_path / 'ssga4'
    earlier.mkdir()
    (earlier / 'last_checkpoint').write_text('x.pth')
    os.utime(earlier / 'last_checkpoint', (time.time() - 60, time.time() - 60))
    one = study.Study(str(tmp_path), str(tmp_path / 'd'), 0, ['headline'])
    (tmp_path / 'base').mkdir()
    (tmp_path / 'base' / 'last_checkpoint').write_text('y.pth')  # trained by this invocation
    one.train_config('base', 'cfg.py', [], 1)
    one.train_config('ssga4', 'cfg.py', [], 1)
    one.train_config('ssga4', 'cfg.py', [], 1)  # asked for again: still one reused step
    assert one.skipped == ['train_ssga4']


def test_a_reused_training_keeps_the_thread_count_it_ran_with(tmp_path, monkeypatch):
    """A training's thread count decides its float-level order, so the report names each
    training's count: one reused from an earlier invocation keeps the count it ran with, not
    the one this invocation would have used."""
    def fake_run(self, name, cmd, threads):
        work = Path(cmd[cmd.index('--work-dir') + 1])
        work.mkdir(parents=True, exist_ok=True)
        (work / 'last_checkpoint').write_text(str(work / 'ckpt.pth'))

    monkeypatch.setattr(study.Study, 'run', fake_run)
    study.Study(str(tmp_path), str(tmp_path / 'd'), 0, ['headline']).train_config(
        'base', 'cfg.py', [], 2)
    again = study.Study(str(tmp_path), str(tmp_path / 'd'), 0, ['headline'])
    again.train_config('base', 'cfg.py', [], 1)  # reused
    again.train_config('ssga4', 'cfg.py', [], 1)
    assert again.training_threads == {'base': 2, 'ssga4': 1}
    assert again.asked_trainings == ['base', 'ssga4']
    mixed = report.training_threads(
        dict(training_threads={'base': 2, 'ssga4': 1, 'data_seed1/base': None}))
    assert mixed.startswith(' Torch threads per training: base 2, ssga4 1, '
                            'data_seed1/base unknown (')
    assert report.training_threads(dict(training_threads={'base': 1, 'ssga4': 1})).startswith(
        ' Every training ran with 1 torch thread (')
    assert report.training_threads({}) == ''
