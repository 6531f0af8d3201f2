"""DynamicStopHook reconfigures a trained model for val/test and reports the stages used."""
import json
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from mmengine.logging import MessageHub, MMLogger

from ssga_mmdet.engine import DynamicStopHook

sys.path.insert(0, str(Path(__file__).parent))
from test_ssga_model import build, clip, perturb_stages, predict_clip  # noqa: E402


def fake_runner(model, work_dir):
    return SimpleNamespace(model=model, work_dir=str(work_dir),
                           logger=MMLogger.get_instance('dynamic_stop_test'),
                           message_hub=MessageHub.get_instance('dynamic_stop_test'))


def test_hook_sets_delta_and_max_stages_and_writes_the_histogram(tmp_path):
    model = build(num_stages=3)
    perturb_stages(model)
    runner = fake_runner(model, tmp_path)
    hook = DynamicStopHook(delta=1.0, max_stages=2)
    model.stages_used.extend([7, 7])  # left over from an earlier run: must be cleared
    hook.before_test_epoch(runner)
    assert model.ssga_head.delta == 1.0 and model.ssga_head.test_stages == 2
    predict_clip(model, torch.randn(4, 3, 64, 64), clip(4))
    hook.after_test_epoch(runner)
    report = json.loads((tmp_path / 'stages_used_test.json').read_text())
    assert report['per_frame'] == [2, 2, 2, 2]
    assert report['mean'] == 2.0 and report['histogram'] == {'2': 4}
    assert runner.message_hub.get_info('test/mean_stages_used') == 2.0

    DynamicStopHook(delta=-1.0).before_val_epoch(runner)  # max_stages stays at 2
    predict_clip(model, torch.randn(3, 3, 64, 64), clip(3, video_id=2))
    DynamicStopHook().after_val_epoch(runner)
    assert json.loads((tmp_path / 'stages_used_val.json').read_text())['per_frame'] == [1, 1, 1]


def test_hook_rejects_more_stages_than_trained_and_other_models(tmp_path):
    model = build(num_stages=2)
    with pytest.raises(ValueError, match='trained with 2 stages'):
        DynamicStopHook(max_stages=3).before_test_epoch(fake_runner(model, tmp_path))
    with pytest.raises(TypeError, match='needs an SSGAVideoDetector'):
        DynamicStopHook().before_test_epoch(fake_runner(torch.nn.Linear(1, 1), tmp_path))
