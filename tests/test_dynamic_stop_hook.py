"""DynamicStopHook reports the stages used per frame and checks the training pipeline; the
test-time settings themselves live only in the head's test_cfg."""
import json
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from mmengine.config import ConfigDict
from mmengine.logging import MessageHub, MMLogger

from ssga_mmdet.engine import DynamicStopHook

sys.path.insert(0, str(Path(__file__).parent))
from test_ssga_model import build, clip, perturb_stages  # noqa: E402


def fake_runner(model, work_dir, train_pipeline=()):
    cfg = ConfigDict(train_dataloader=dict(dataset=dict(pipeline=list(train_pipeline))))
    return SimpleNamespace(model=model, work_dir=str(work_dir), cfg=cfg,
                           logger=MMLogger.get_instance('dynamic_stop_test'),
                           message_hub=MessageHub.get_instance('dynamic_stop_test'))


def run_loop(hook, runner, model, images, track, mode='test'):
    """What mmengine's Val/TestLoop does around each batch, with the model's real outputs."""
    getattr(hook, f'before_{mode}_epoch')(runner)
    model.eval()
    with torch.no_grad():
        for t in range(len(track)):
            frame = clip(1, video_id=track[t].video_id, start=track[t].frame_id)
            outputs = model.predict(images[None, t:t + 1], [frame])
            getattr(hook, f'after_{mode}_iter')(runner, t, None, outputs)
    getattr(hook, f'after_{mode}_epoch')(runner)


def test_hook_reports_the_stages_each_frame_used(tmp_path):
    model = build(num_stages=3)
    perturb_stages(model)
    runner = fake_runner(model, tmp_path)
    hook = DynamicStopHook()
    model.ssga_head.max_stages = 2  # what test_cfg.max_stages=2 sets
    model.ssga_head.delta = 1.0
    run_loop(hook, runner, model, torch.randn(4, 3, 64, 64), clip(4))
    report = json.loads((tmp_path / 'stages_used_test.json').read_text())
    assert report['per_frame'] == [2, 2, 2, 2] and report['max_stages'] == 2
    assert report['mean'] == 2.0 and report['histogram'] == {'2': 4}
    assert runner.message_hub.get_info('test/mean_stages_used') == 2.0

    model.ssga_head.delta = -1.0  # a second run starts counting afresh
    run_loop(hook, runner, model, torch.randn(3, 3, 64, 64), clip(3, video_id=2), 'val')
    assert json.loads((tmp_path / 'stages_used_val.json').read_text())['per_frame'] == [1, 1, 1]


def test_hook_refuses_settings_it_does_not_own_and_points_to_test_cfg():
    for key in ('delta', 'max_stages', 'stop_on', 'scores'):
        with pytest.raises(ValueError, match=f'model.ssga_head.test_cfg.{key}'):
            DynamicStopHook(**{key: 1})
    with pytest.raises(TypeError, match='unknown argument'):
        DynamicStopHook(deltas=0.9)


def test_hook_rejects_more_stages_than_trained_and_other_models(tmp_path):
    model = build(num_stages=2)
    model.ssga_head.max_stages = 3
    with pytest.raises(ValueError, match='trained with 2 stages'):
        DynamicStopHook().before_test_epoch(fake_runner(model, tmp_path))
    with pytest.raises(TypeError, match='needs an SSGAVideoDetector'):
        DynamicStopHook().before_test_epoch(fake_runner(torch.nn.Linear(1, 1), tmp_path))


def test_training_refuses_a_pipeline_that_orders_or_counts_references_otherwise(tmp_path):
    model = build(num_stages=2)  # stage_order 'descending'
    hook = DynamicStopHook()
    sampler = dict(type='PastRefFrameSample', num_ref_frames=2, order='descending')
    hook.before_train(fake_runner(model, tmp_path, [sampler]))  # consistent: passes
    with pytest.raises(ValueError, match="'ascending' order .* 'descending'"):
        hook.before_train(fake_runner(model, tmp_path, [{**sampler, 'order': 'ascending'}]))
    with pytest.raises(ValueError, match='num_ref_frames=3 but the SSGA head has 2 stages'):
        hook.before_train(fake_runner(model, tmp_path, [{**sampler, 'num_ref_frames': 3}]))
