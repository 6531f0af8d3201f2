"""The installed stack: the plugin registers itself, mmcv's compiled ops run, OpenCV is the
headless build, and mmengine's own checkpoints load (and only them) under weights_only."""
import importlib.metadata as metadata
import io
import os
import pickle

import pytest
import torch
from mmengine.model import BaseModel
from mmengine.runner import Runner
from torch.utils.data import Dataset

import ssga_mmdet
from ssga_mmdet.compat import restricted_getattr


def test_import_registers_plugin_modules_in_mmdet_registries():
    from mmdet.registry import HOOKS, MODELS
    assert MODELS.get('SSGAVideoDetector') is ssga_mmdet.models.SSGAVideoDetector
    assert MODELS.get('StepwiseGLAHead') is ssga_mmdet.models.StepwiseGLAHead
    assert HOOKS.get('DynamicStopHook') is ssga_mmdet.engine.DynamicStopHook


def test_mmcv_compiled_ops_run():
    from mmcv.ops import RoIAlign, nms
    boxes = torch.tensor([[0., 0., 10., 10.], [1., 1., 11., 11.], [20., 20., 30., 30.]])
    scores = torch.tensor([0.9, 0.8, 0.7])
    _, keep = nms(boxes, scores, iou_threshold=0.5)
    assert keep.tolist() == [0, 2]  # the second box overlaps the first with IoU 0.68
    feat = torch.arange(16.).view(1, 1, 4, 4)  # value = 4 * y + x at pixel centres
    roi = torch.tensor([[0., 0., 0., 4., 4.]])
    out = RoIAlign(output_size=2, spatial_scale=1.0, sampling_ratio=2, aligned=True)(feat, roi)
    # bin centres sample the mean of each 2x2 quadrant of the ramp
    assert torch.allclose(out.view(2, 2), torch.tensor([[2.5, 4.5], [10.5, 12.5]]))


def test_opencv_is_the_headless_build():
    installed = {d.metadata['Name'].lower() for d in metadata.distributions()}
    assert 'opencv-python-headless' in installed
    assert 'opencv-python' not in installed
    import cv2
    assert 'GUI:' in cv2.getBuildInformation()
    gui = cv2.getBuildInformation().split('GUI:')[1].split('\n')[0].strip()
    assert gui == 'NONE'


class _Regressor(BaseModel):
    def __init__(self):
        super().__init__()
        self.linear = torch.nn.Linear(2, 1)

    def forward(self, inputs, data_samples=None, mode='tensor'):
        out = self.linear(inputs)
        if mode == 'loss':
            return dict(loss=((out - data_samples) ** 2).mean())
        return out


class _Points(Dataset):
    def __len__(self):
        return 8

    def __getitem__(self, i):
        return dict(inputs=torch.tensor([i, 1.]), data_samples=torch.tensor([2. * i]))


def _runner(work_dir, max_epochs, **kwargs):
    return Runner(
        model=_Regressor(), work_dir=str(work_dir),
        train_dataloader=dict(dataset=_Points(), batch_size=4, collate_fn=dict(
            type='default_collate'), sampler=dict(type='DefaultSampler', shuffle=False)),
        optim_wrapper=dict(optimizer=dict(type='SGD', lr=0.01)),
        train_cfg=dict(by_epoch=True, max_epochs=max_epochs),
        default_hooks=dict(checkpoint=dict(type='CheckpointHook', interval=1)),
        randomness=dict(seed=0), **kwargs)


def test_runner_resume_and_load_from_under_weights_only(tmp_path):
    first = _runner(tmp_path, 1)
    first.train()
    ckpt = tmp_path / 'epoch_1.pth'
    # the checkpoint really carries what weights_only refuses without the allow-list
    raw = torch.load(ckpt, weights_only=True)
    assert type(raw['message_hub']['log_scalars']['train/loss']).__name__ == 'HistoryBuffer'

    resumed = _runner(tmp_path, 2, resume=True)
    resumed.train()
    assert resumed.epoch == 2 and resumed.iter == 4

    loaded = _runner(tmp_path / 'other', 1, load_from=str(ckpt))
    loaded.load_or_resume()
    assert torch.equal(loaded.model.linear.weight, first.model.linear.weight)


class _RunsCode:
    def __reduce__(self):
        return (os.system, ('echo pwned',))


class _ReachesGetattr:
    """getattr on an allow-listed class, for an attribute that is not a statistic."""

    def __reduce__(self):
        from mmengine.logging import HistoryBuffer
        return (getattr, (HistoryBuffer, '__subclasses__'))


@pytest.mark.parametrize('payload', [_RunsCode(), _ReachesGetattr()])
def test_other_pickled_objects_are_still_refused(payload):
    buffer = io.BytesIO()
    torch.save({'state_dict': {}, 'meta': payload}, buffer)
    buffer.seek(0)
    with pytest.raises(pickle.UnpicklingError):
        torch.load(buffer, weights_only=True)


def test_restricted_getattr_allows_only_history_buffer_statistics():
    from mmengine.logging import HistoryBuffer
    assert restricted_getattr(HistoryBuffer, 'mean') is HistoryBuffer.mean
    with pytest.raises(pickle.UnpicklingError):
        restricted_getattr(HistoryBuffer, '__init__')
    with pytest.raises(pickle.UnpicklingError):
        restricted_getattr(os, 'system')
