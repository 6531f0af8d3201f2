"""The ToyVID study's plan and report: every run the report reads is one the study scores, the
ablation variants really change the trained model, and the report's figures and target
verdicts are computed from the runs' own files (hand-made here)."""
import argparse
import json
import sys
from pathlib import Path

import pytest
from mmengine.config import Config, DictAction

sys.path.insert(0, str(Path(__file__).parent))
from tool_loading import REPO, load_tool  # noqa: E402

study = load_tool('tools/toy_vid_study.py')
report = load_tool('tools/analysis_tools/toy_vid_report.py')


def ssga_cfg(options):
    """The SSGA config as tools/train.py sees it with these --cfg-options."""
    cfg = Config.fromfile(str(REPO / study.SSGA_CFG))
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
    assert sample.type == 'PastRefFrameSample' and sample.frame_range >= num


def test_order_and_roi_variants():
    cfg = ssga_cfg(study.order_options('ascending'))
    assert cfg.model.stage_order == 'ascending'
    assert cfg.train_dataloader.dataset.pipeline[0].order == 'ascending'
    assert ssga_cfg(study.VARIANTS['matched'][1]).model.ssga_head.roi_source == 'matched'
    assert ssga_cfg([]).model.ssga_head.roi_source == 'glimpse'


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


def fake_study(root: Path, degraded_ap50: dict, clean_ap50: dict, maps: dict, stages: dict):
    """A study dir whose runs have the given AP50 (degraded/clean, %) and mAP (all, %)."""
    for run, _, _, _ in study.evaluations():
        work = root / 'test' / run
        work.mkdir(parents=True)
        m = maps.get(run, 20.0) / 100
        subsets = {s: dict(bbox_mAP=m, bbox_mAP_50=2 * m, bbox_mAP_75=m / 2)
                   for s in report.SUBSETS}
        subsets['degraded']['bbox_mAP_50'] = degraded_ap50.get(run, 30.0) / 100
        subsets['clean']['bbox_mAP_50'] = clean_ap50.get(run, 40.0) / 100
        (work / 'test.leaderboard.json').write_text(json.dumps(dict(subsets=subsets)))
        if run != 'base':
            (work / 'stages_used_test.json').write_text(
                json.dumps(dict(mean=stages.get(run, 4.0))))
    rows = [dict(delta=d, fps=10.0 / (1 + i), stages=4 - i)
            for i, d in enumerate([1.0, 0.9, 0.8, 0.7, 0.5])]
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
