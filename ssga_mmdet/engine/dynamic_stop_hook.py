"""Reports how many SSGA stages the frames of a val/test run used, and checks when training
starts that the pipeline feeds the stages as the model will read them at test."""
import json
import os.path as osp
from collections import Counter
from typing import List

from mmdet.registry import HOOKS
from mmengine.dist import all_gather_object, is_main_process
from mmengine.hooks import Hook
from mmengine.model import is_model_wrapper

from ..models.ssga.stepwise_gla_head import TEST_CFG_KEYS


@HOOKS.register_module()
class DynamicStopHook(Hook):
    """After every val/test run: logs the mean and histogram of stages used per frame (read
    from each predicted frame's ``metainfo['stages_used']``), puts the mean into the message
    hub as ``<val|test>/mean_stages_used`` and writes ``<work_dir>/stages_used_<val|test>.json``.

    The test-time settings themselves live in one place, the head's test_cfg
    (``--cfg-options model.ssga_head.test_cfg.delta=0.8``); this hook takes none of them, so
    a value can never be set twice with one silently winning.

    Before training it checks the model against the training pipeline's
    ``PastRefFrameSample``: the same stage order and one reference per stage.
    """
    priority = 'NORMAL'

    def __init__(self, **settings):
        for key in settings:
            if key in TEST_CFG_KEYS:
                raise ValueError(f'DynamicStopHook no longer takes {key}: set it where the '
                                 f'model reads it, model.ssga_head.test_cfg.{key} (e.g. '
                                 f'--cfg-options model.ssga_head.test_cfg.{key}=...)')
            raise TypeError(f'DynamicStopHook got an unknown argument {key!r}')
        self._used: List[int] = []

    @staticmethod
    def _model(runner):
        model = runner.model.module if is_model_wrapper(runner.model) else runner.model
        if not hasattr(model, 'ssga_head'):
            raise TypeError(f'DynamicStopHook needs an SSGAVideoDetector, got '
                            f'{type(model).__name__}')
        return model

    def before_train(self, runner) -> None:
        model = self._model(runner)
        for transform in _pipeline_transforms(runner.cfg.get('train_dataloader', {})):
            if str(transform.get('type', '')).split('.')[-1] != 'PastRefFrameSample':
                continue
            order = transform.get('order', 'descending')
            if order != model.stage_order:
                raise ValueError(f'the training pipeline samples references in {order!r} '
                                 f'order (PastRefFrameSample.order) but the model reads them '
                                 f'in {model.stage_order!r} order at test '
                                 f'(model.stage_order): set both to the same value')
            refs = transform.get('num_ref_frames', 4)
            if refs != model.ssga_head.num_stages:
                raise ValueError(f'PastRefFrameSample.num_ref_frames={refs} but the SSGA head '
                                 f'has {model.ssga_head.num_stages} stages (one reference each)')

    def _start(self, runner) -> None:
        model = self._model(runner)
        model.ssga_head.test_stages  # validates max_stages against the trained stages
        model.memory.reset()
        self._used = []

    def _collect(self, outputs) -> None:
        for track in outputs or []:
            for frame in (track if hasattr(track, 'video_data_samples') else [track]):
                if 'stages_used' in frame.metainfo:
                    self._used.append(int(frame.metainfo['stages_used']))

    def _report(self, runner, mode: str) -> None:
        model = self._model(runner)
        # every rank detects its own videos: gather them all (a no-op in one process)
        used = [n for rank in all_gather_object(self._used) for n in rank]
        if not used:
            return
        histogram = dict(sorted(Counter(used).items()))
        mean = sum(used) / len(used)
        head = model.ssga_head
        # on every rank: mmengine's LoggerHook writes the metrics json from each rank
        runner.message_hub.update_info(f'{mode}/mean_stages_used', mean)
        if not is_main_process():
            return
        runner.logger.info(
            f'SSGA {mode}: delta={head.delta} on {head.stop_on}, max_stages={head.test_stages}, '
            f'scores={head.test_scores}, '
            f'mean stages used {mean:.3f} over {len(used)} frames, histogram {histogram}')
        with open(osp.join(runner.work_dir, f'stages_used_{mode}.json'), 'w') as f:
            json.dump(dict(delta=head.delta, stop_on=head.stop_on, max_stages=head.test_stages,
                           scores=head.test_scores,
                           mean=mean, histogram=histogram, per_frame=used), f)

    def before_val_epoch(self, runner) -> None:
        self._start(runner)

    def before_test_epoch(self, runner) -> None:
        self._start(runner)

    def after_val_iter(self, runner, batch_idx, data_batch=None, outputs=None) -> None:
        self._collect(outputs)

    def after_test_iter(self, runner, batch_idx, data_batch=None, outputs=None) -> None:
        self._collect(outputs)

    def after_val_epoch(self, runner, metrics=None) -> None:
        self._report(runner, 'val')

    def after_test_epoch(self, runner, metrics=None) -> None:
        self._report(runner, 'test')


def _pipeline_transforms(dataloader_cfg) -> list:
    """The transforms of a dataloader config's (possibly wrapped) dataset pipeline."""
    dataset = dataloader_cfg.get('dataset') or {}
    while 'pipeline' not in dataset and isinstance(dataset.get('dataset'), dict):
        dataset = dataset['dataset']  # RepeatDataset and friends
    datasets = dataset.get('datasets') if 'pipeline' not in dataset else [dataset]
    return [t for d in (datasets or []) for t in d.get('pipeline', [])]
