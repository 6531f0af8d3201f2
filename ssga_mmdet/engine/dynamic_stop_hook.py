"""Reconfigure a trained SSGA model for val/test and report how many stages frames used."""
import json
import os.path as osp
from collections import Counter
from typing import Optional

from mmdet.registry import HOOKS
from mmengine.dist import all_gather_object, is_main_process
from mmengine.hooks import Hook
from mmengine.model import is_model_wrapper


@HOOKS.register_module()
class DynamicStopHook(Hook):
    """Sets the head's ``delta`` and ``max_stages`` before every val/test run (so
    ``--cfg-options custom_hooks.0.delta=0.8`` changes a trained model without retraining),
    then logs the mean and histogram of stages used per frame and writes them to
    ``<work_dir>/stages_used_<val|test>.json``.

    Args:
        delta (float, optional): agreement threshold of the dynamic stop (see
            ``StepwiseGLAHead.agreement``); None keeps the model's.
        max_stages (int, optional): at most this many stages; None keeps the model's.
    """
    priority = 'NORMAL'

    def __init__(self, delta: Optional[float] = None, max_stages: Optional[int] = None):
        self.delta = delta
        self.max_stages = max_stages

    def _model(self, runner):
        model = runner.model.module if is_model_wrapper(runner.model) else runner.model
        if not hasattr(model, 'ssga_head'):
            raise TypeError(f'DynamicStopHook needs an SSGAVideoDetector, got '
                            f'{type(model).__name__}')
        return model

    def _configure(self, runner) -> None:
        model = self._model(runner)
        if self.delta is not None:
            model.ssga_head.delta = self.delta
        if self.max_stages is not None:
            model.ssga_head.max_stages = self.max_stages
        model.ssga_head.test_stages  # validates max_stages against the trained stages
        model.memory.reset()
        model.stages_used.clear()

    def _report(self, runner, mode: str) -> None:
        model = self._model(runner)
        # every rank detects its own videos: gather them all (a no-op in one process)
        used = [n for rank in all_gather_object(list(model.stages_used)) for n in rank]
        if not used:
            return
        histogram = dict(sorted(Counter(used).items()))
        mean = sum(used) / len(used)
        # on every rank: mmengine's LoggerHook writes the metrics json from each rank
        runner.message_hub.update_info(f'{mode}/mean_stages_used', mean)
        if not is_main_process():
            return
        runner.logger.info(
            f'SSGA {mode}: delta={model.ssga_head.delta} on {model.ssga_head.stop_on}, '
            f'max_stages={model.ssga_head.test_stages}, mean stages used {mean:.3f} over '
            f'{len(used)} frames, histogram {histogram}')
        with open(osp.join(runner.work_dir, f'stages_used_{mode}.json'), 'w') as f:
            json.dump(dict(delta=model.ssga_head.delta, stop_on=model.ssga_head.stop_on,
                           max_stages=model.ssga_head.test_stages,
                           mean=mean, histogram=histogram, per_frame=used), f)

    def before_val_epoch(self, runner) -> None:
        self._configure(runner)

    def before_test_epoch(self, runner) -> None:
        self._configure(runner)

    def after_val_epoch(self, runner, metrics=None) -> None:
        self._report(runner, 'val')

    def after_test_epoch(self, runner, metrics=None) -> None:
        self._report(runner, 'test')
