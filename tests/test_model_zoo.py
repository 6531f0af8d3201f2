"""The model zoo: each config folder's metafile.yml follows OpenMMLab's schema, names only
configs that exist and build, and names all of them; update_model_zoo.py fills the README
tables and the metafile from a study's json files."""
import json
import re
import shutil
import sys
from pathlib import Path

import pytest
import yaml
from mmdet.registry import MODELS
from mmengine.config import Config
from mmengine.registry import init_default_scope

sys.path.insert(0, str(Path(__file__).parent))
from tool_loading import load_tool  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
FOLDERS = ('ssga', 'smca_detr', 'selsa')
METAFILES = [REPO / 'configs' / f / 'metafile.yml' for f in FOLDERS]
SSGA_TOY = 'configs/ssga/ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py'
DINO_TOY = 'configs/ssga/ssga_dino-3scale_r18-tiny_1xb4-300iter_toyvid.py'


def load(path: Path) -> dict:
    assert path.is_file(), f'{path} missing: run tools/misc/update_model_zoo.py'
    return yaml.safe_load(path.read_text())


@pytest.mark.parametrize('path', METAFILES, ids=lambda p: p.parent.name)
def test_metafile_follows_the_schema_and_lists_every_config(path):
    meta = load(path)
    collections = {c['Name']: c for c in meta['Collections']}
    for collection in collections.values():
        assert {'Name', 'Metadata', 'Paper', 'README', 'Code'} <= set(collection)
        assert collection['Paper']['URL'].startswith('https://') and collection['Paper']['Title']
        assert (REPO / collection['README']).is_file()
    models = meta['Models'] or []
    for model in models:
        assert {'Name', 'In Collection', 'Config', 'Metadata', 'Weights'} <= set(model), model
        assert model['In Collection'] in collections
        assert (REPO / model['Config']).is_file(), model['Config']
        assert Path(model['Config']).stem == model['Name']
        assert model['Metadata']['Training Data']
        for result in model.get('Results', []):
            assert {'Task', 'Dataset', 'Metrics'} <= set(result) and result['Metrics']
    if models:
        for collection in collections.values():
            assert (REPO / collection['Code']['URL']).exists(), collection['Code']
    listed = {m['Config'] for m in models}
    present = {p.relative_to(REPO).as_posix() for p in path.parent.glob('*.py')}
    assert present == listed, ('configs not in the metafile (rerun '
                               'tools/misc/update_model_zoo.py)', present - listed,
                               'named but missing', listed - present)


@pytest.mark.parametrize(
    'model', [m for p in METAFILES if p.is_file() for m in load(p)['Models'] or []],
    ids=lambda m: m['Name'])
def test_every_config_a_metafile_names_builds(model):
    init_default_scope('mmdet')
    cfg = Config.fromfile(str(REPO / model['Config']))
    assert sum(p.numel() for p in MODELS.build(cfg.model).parameters()) > 0
    loop = {'Epochs': cfg.train_cfg.get('max_epochs'), 'Iterations': cfg.train_cfg.get('max_iters')}
    for key in ('Epochs', 'Iterations'):
        if key in model['Metadata']:
            assert model['Metadata'][key] == loop[key], (model['Config'], key)


def leaderboard(values: dict) -> dict:
    """A test.leaderboard.json with the given fractions: {(subset, key): value}."""
    subsets = {}
    for (subset, key), value in values.items():
        subsets.setdefault(subset, {})[key] = value
    return {'subsets': subsets}


def fake_study(root: Path, names=('base', 'ssga4_d0.9', 'ssga4_all', 'selsa4')) -> dict:
    """A study dir with the runs the SSGA (and SELSA) ToyVID rows read; run -> values."""
    runs = {}
    for i, run in enumerate(names):
        values = {('all', 'bbox_mAP'): 0.3012 + i / 10, ('all', 'bbox_mAP_50'): 0.5549 + i / 10,
                  ('degraded', 'bbox_mAP_50'): 0.4066 + i / 10,
                  ('clean', 'bbox_mAP_50'): 0.6071 + i / 20, ('all', 'vid_AP50'): None}
        (root / 'test' / run).mkdir(parents=True)
        (root / 'test' / run / 'test.leaderboard.json').write_text(json.dumps(leaderboard(values)))
        if run.startswith('ssga'):
            (root / 'test' / run / 'stages_used_test.json').write_text(
                json.dumps({'mean': 2.3456 + i}))
        runs[run] = values
    (root / 'study.json').write_text(json.dumps(dict(
        device='CPU (test); 2 CPU cores', ssga_config=SSGA_TOY,
        selsa_config='configs/selsa/selsa_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py',
        base_config='configs/toy/faster-rcnn_r18-tiny_fpn_1xb8-4e_toyvid.py')))
    (root / 'report.md').write_text('# ToyVID study\n\n| model | AP50 |\n|---|---|\n'
                                    '| base | 55.5 |\n\n![plot](main_ap50.png)\n')
    (root / 'benchmark.json').write_text(json.dumps(dict(
        device='CPU', base_fps=12.34, rows=[dict(delta=1.0, fps=5.54), dict(delta=0.9, fps=7.26)])))
    (root / 'benchmark_selsa4.json').write_text(json.dumps(dict(
        device='CPU', base_fps=12.0, rows=[dict(delta=1.0, fps=3.04)])))
    return runs


def block(readme: str, key: str) -> str:
    return readme.split(f'<!-- model-zoo:{key} -->')[1].split(f'<!-- /model-zoo:{key} -->')[0]


def table_rows(readme: str, key: str) -> dict:
    lines = [line for line in block(readme, key).splitlines() if line.startswith('|')]
    header = [c.strip() for c in lines[0].strip('|').split('|')]
    return {row[0]: dict(zip(header, row)) for row in
            ([c.strip() for c in line.strip('|').split('|')] for line in lines[2:])}


@pytest.fixture
def checkout(tmp_path):
    shutil.copytree(REPO / 'configs', tmp_path / 'configs')
    for folder in FOLDERS:
        (tmp_path / 'configs' / folder).mkdir(exist_ok=True)
    return tmp_path


def test_update_model_zoo_writes_the_study_figures(checkout, tmp_path_factory):
    study = tmp_path_factory.mktemp('study')
    runs = fake_study(study)
    tool = load_tool('tools/misc/update_model_zoo.py')
    tool.main(['--study', str(study), '--root', str(checkout)])

    rows = table_rows((checkout / 'configs/ssga/README.md').read_text(), 'toyvid')
    labels = {'base': 'base detector alone (frozen in the video model)',
              'ssga4_d0.9': '+SSGA, delta 0.9 (default)', 'ssga4_all': '+SSGA, all 4 stages'}
    columns = {('all', 'bbox_mAP'): 'mAP', ('all', 'bbox_mAP_50'): 'AP50',
               ('degraded', 'bbox_mAP_50'): 'AP50 degraded', ('clean', 'bbox_mAP_50'): 'AP50 clean',
               ('all', 'vid_AP50'): 'VID AP50'}
    for run in labels:
        row, values = rows[labels[run]], runs[run]
        for where, column in columns.items():
            want = '-' if values[where] is None else f'{100 * values[where]:.1f}'
            assert row[column] == want, (run, column, row)
    assert (rows[labels['base']]['FPS'], rows[labels['ssga4_d0.9']]['FPS'],
            rows[labels['ssga4_all']]['FPS']) == ('12.3', '7.3', '5.5')
    assert rows[labels['ssga4_d0.9']]['mean stages'] == '3.35'
    assert rows[labels['base']]['mean stages'] == '-'
    assert '../toy/faster-rcnn_r18-tiny_fpn_1xb8-4e_toyvid.py' in rows[labels['base']]['config']

    meta = yaml.safe_load((checkout / 'configs/ssga/metafile.yml').read_text())
    toy = next(m for m in meta['Models'] if m['Config'] == SSGA_TOY)
    metrics = toy['Results'][0]['Metrics']
    assert toy['Results'][0]['Dataset'] == 'ToyVID'
    assert metrics['box AP'] == round(100 * runs['ssga4_d0.9'][('all', 'bbox_mAP')], 1)
    assert metrics['box AP@0.5 (degraded frames)'] == round(
        100 * runs['ssga4_d0.9'][('degraded', 'bbox_mAP_50')], 1)
    assert 'VID AP@0.5' not in metrics  # undefined in the json: left out, not zero
    imagenet = [m for m in meta['Models'] if m['Config'].endswith('_imagenetvid.py')]
    assert imagenet and all('Results' not in m for m in imagenet)

    results = (checkout / 'docs' / 'results.md').read_text()  # the report, as the docs page
    assert '| base | 55.5 |' in results and 'main_ap50.png' not in results
    assert results.startswith('<!-- Written by tools/misc/update_model_zoo.py')

    selsa = table_rows((checkout / 'configs/selsa/README.md').read_text(), 'toyvid')['+SELSA']
    assert selsa['AP50 degraded'] == f'{100 * runs["selsa4"][("degraded", "bbox_mAP_50")]:.1f}'
    assert (selsa['FPS'], selsa['mean stages']) == ('3.0', '-')


def test_a_study_on_other_seeds_becomes_its_own_docs_page(checkout, tmp_path_factory):
    study, unseen = tmp_path_factory.mktemp('study'), tmp_path_factory.mktemp('unseen')
    fake_study(study)
    tool = load_tool('tools/misc/update_model_zoo.py')
    tool.main(['--study', str(study), '--root', str(checkout)])
    assert not (checkout / 'docs' / 'results_unseen.md').exists()  # only when asked
    assert 'results_unseen' not in (checkout / 'configs/ssga/README.md').read_text()
    (unseen / 'study.json').write_text(json.dumps(dict(data_seeds=[17, 23])))
    (unseen / 'report.md').write_text('# ToyVID study\n\n| base | 41.7 |\n![p](main_ap50.png)\n')
    tool.main(['--study', str(study), '--root', str(checkout), '--unseen-study', str(unseen)])
    page = (checkout / 'docs' / 'results_unseen.md').read_text()
    assert page.splitlines()[0] == ('<!-- Written by tools/misc/update_model_zoo.py from the '
                                    "ToyVID study's report.md (tools/toy_vid_study.py "
                                    '--data-seeds 17 23); rerun it rather than editing. -->')
    assert '| base | 41.7 |' in page and 'main_ap50.png' not in page
    assert '| base | 55.5 |' in (checkout / 'docs' / 'results.md').read_text()  # unchanged
    assert '[docs/results_unseen.md](../../docs/results_unseen.md)' in (
        checkout / 'configs/ssga/README.md').read_text()  # the model zoo points to it
    # a study of other video lengths or training seeds says which in the page's command
    (unseen / 'study.json').write_text(json.dumps(dict(
        data_seeds=[17, 23], num_frames={'17': 20, '23': 12}, train_seeds=[0, 1])))
    tool.main(['--study', str(study), '--root', str(checkout), '--unseen-study', str(unseen)])
    assert ('(tools/toy_vid_study.py --data-seeds 17 23 --num-frames 20 12 --train-seeds 0 1)' in
            (checkout / 'docs' / 'results_unseen.md').read_text().splitlines()[0])
    with pytest.raises(SystemExit, match='no report.md'):
        tool.main(['--study', str(study), '--root', str(checkout),
                   '--unseen-study', str(tmp_path_factory.mktemp('empty'))])


def test_dino_rows_come_from_the_studys_detr_part(checkout, tmp_path_factory):
    study = tmp_path_factory.mktemp('study')
    dino = ('dino_base', 'dino_base_nms', 'dino_ssga4_seed0_d0.9', 'dino_ssga4_seed0_all')
    runs = fake_study(study, names=('base', 'ssga4_d0.9', 'ssga4_all') + dino)
    meta = json.loads((study / 'study.json').read_text())
    meta.update(detr_base_config='configs/toy/dino-3scale_r18-tiny_1xb8-8e_toyvid.py',
                detr_ssga_config=DINO_TOY)
    (study / 'study.json').write_text(json.dumps(meta))
    (study / 'benchmark_dino.json').write_text(json.dumps(dict(
        device='CPU', base_fps=8.0, rows=[dict(delta=1.0, fps=6.0), dict(delta=0.9, fps=6.5)])))
    load_tool('tools/misc/update_model_zoo.py').main(
        ['--study', str(study), '--root', str(checkout)])
    rows = table_rows((checkout / 'configs/ssga/README.md').read_text(), 'toyvid')
    base = rows['DINO alone (frozen in the video model)']
    assert base['AP50'] == f'{100 * runs["dino_base"][("all", "bbox_mAP_50")]:.1f}'
    assert base['FPS'] == '8.0' and '../toy/dino-3scale_r18-tiny_1xb8-8e_toyvid.py' in base['config']
    assert base['schedule'] == '-'  # the base is not trained on the video model's schedule
    nms = rows["DINO alone, through +SSGA's NMS (seed 0's model, no stage; not timed)"]
    assert nms['AP50 clean'] == f'{100 * runs["dino_base_nms"][("clean", "bbox_mAP_50")]:.1f}'
    assert nms['FPS'] == '-' and DINO_TOY.split('/')[-1] in nms['config']
    every = rows['+SSGA, all 4 stages (finetune seed 0)']
    assert every['FPS'] == '6.0' and every['AP50 degraded'] == (
        f'{100 * runs["dino_ssga4_seed0_all"][("degraded", "bbox_mAP_50")]:.1f}')
    meta = yaml.safe_load((checkout / 'configs/ssga/metafile.yml').read_text())
    entry = next(m for m in meta['Models'] if m['Config'] == DINO_TOY)
    assert entry['Results'][0]['Metrics']['box AP'] == round(
        100 * runs['dino_ssga4_seed0_d0.9'][('all', 'bbox_mAP')], 1)


def test_a_study_without_a_run_leaves_that_row_unmeasured(checkout, tmp_path_factory):
    study = tmp_path_factory.mktemp('study')
    fake_study(study, names=('base', 'ssga4_d0.9', 'ssga4_all'))  # from before SELSA joined
    load_tool('tools/misc/update_model_zoo.py').main(
        ['--study', str(study), '--root', str(checkout)])
    selsa = (checkout / 'configs/selsa/README.md').read_text()
    assert 'not measured yet: run `make study`' in selsa
    assert '+SSGA, delta 0.9 (default)' in (checkout / 'configs/ssga/README.md').read_text()


def test_update_model_zoo_without_a_study_lists_the_configs_that_exist(checkout, tmp_path):
    for config in (checkout / 'configs/selsa').glob('*.py'):  # as before SELSA landed
        config.unlink()
    extra = checkout / 'configs/smca_detr/smca-detr_r18-extra_1xb8-1e_toyvid.py'
    extra.write_text("_base_ = './smca-detr_r18-tiny_1xb8-4e_toyvid.py'\n")
    before = (checkout / 'configs/ssga/README.md').read_text()
    tool = load_tool('tools/misc/update_model_zoo.py')
    tool.main(['--study', str(tmp_path / 'none'), '--root', str(checkout)])

    after = (checkout / 'configs/ssga/README.md').read_text()
    toy = block(after, 'toyvid')
    assert 'not measured yet: run `make study`' in toy and not re.search(r'\d+\.\d', toy)
    start = '<!-- model-zoo:toyvid -->'
    assert before.split(start)[0] == after.split(start)[0]  # only the blocks change
    assert before.split('## Citation')[1] == after.split('## Citation')[1]
    smca = yaml.safe_load((checkout / 'configs/smca_detr/metafile.yml').read_text())
    assert 'configs/smca_detr/smca-detr_r18-extra_1xb8-1e_toyvid.py' in [
        m['Config'] for m in smca['Models']]
    assert 'not part of `make study`' in (checkout / 'configs/smca_detr/README.md').read_text()
    selsa = yaml.safe_load((checkout / 'configs/selsa/metafile.yml').read_text())
    assert selsa['Models'] == [] and selsa['Collections'][0]['Name'] == 'SELSA'
    assert 'No ToyVID config in this folder yet.' in (
        checkout / 'configs/selsa/README.md').read_text()


def test_update_model_zoo_errors_name_the_file(checkout, tmp_path):
    readme = checkout / 'configs/smca_detr/README.md'
    readme.write_text(readme.read_text().replace('<!-- /model-zoo:coco -->', ''))
    tool = load_tool('tools/misc/update_model_zoo.py')
    with pytest.raises(ValueError, match=r'smca_detr/README.md: no <!-- model-zoo:coco -->'):
        tool.main(['--study', str(tmp_path / 'none'), '--root', str(checkout)])
