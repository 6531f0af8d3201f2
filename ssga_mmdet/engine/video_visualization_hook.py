"""Draw the detections of a video detector during val/test (``tools/test.py --show-dir``).

mmdet's ``DetVisualizationHook`` reads ``img_path`` from each output, which a
``TrackDataSample`` (what SSGA returns: one ``DetDataSample`` per frame) does not have; its
``TrackVisualizationHook`` draws tracks (``pred_track_instances``), not detections. This hook
draws every frame's ``pred_instances`` with the config's visualizer (``DetLocalVisualizer``).
"""
import os.path as osp
from typing import Optional, Sequence

import mmcv
from mmengine.fileio import get
from mmengine.utils import mkdir_or_exist

from mmdet.engine.hooks import DetVisualizationHook
from mmdet.registry import HOOKS
from mmdet.structures import DetDataSample, TrackDataSample


def _frames(outputs: Sequence) -> list:
    """The per-frame ``DetDataSample``s of a batch of ``TrackDataSample``s or
    ``DetDataSample``s, those carrying predictions."""
    frames = []
    for sample in outputs:
        if isinstance(sample, TrackDataSample):
            frames += [f for f in sample.video_data_samples if 'pred_instances' in f]
        else:
            frames.append(sample)
    return frames


@HOOKS.register_module()
class VideoDetVisualizationHook(DetVisualizationHook):
    """``DetVisualizationHook`` for video detectors (and image detectors alike).

    Test: every predicted frame is drawn; with ``test_out_dir`` it is written to
    ``<work_dir>/<timestamp>/<test_out_dir>/<video folder>/<frame file>`` (an absolute
    ``test_out_dir`` is used as is), the video folder being the frame's parent folder.
    Val: the first frame of every ``interval``-th iteration goes to the visualizer's backends.
    Arguments are ``DetVisualizationHook``'s.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._out_dir: Optional[str] = None

    def before_test(self, runner) -> None:
        if self.test_out_dir is not None:
            # resolved once (mmdet's hook re-joins it every iteration)
            self._out_dir = osp.join(runner.work_dir, runner.timestamp, self.test_out_dir)
            mkdir_or_exist(self._out_dir)

    def _image(self, frame: DetDataSample):
        return mmcv.imfrombytes(get(frame.img_path, backend_args=self.backend_args),
                                channel_order='rgb')

    def after_val_iter(self, runner, batch_idx: int, data_batch: dict,
                       outputs: Sequence) -> None:
        if not self.draw:
            return
        frames = _frames(outputs)
        step = runner.iter + batch_idx
        if frames and step % self.interval == 0:
            frame = frames[0]
            self._visualizer.add_datasample(
                osp.basename(frame.img_path) if self.show else 'val_img', self._image(frame),
                data_sample=frame, show=self.show, wait_time=self.wait_time,
                pred_score_thr=self.score_thr, step=step)

    def after_test_iter(self, runner, batch_idx: int, data_batch: dict,
                        outputs: Sequence) -> None:
        if not self.draw:
            return
        for frame in _frames(outputs):
            self._test_index += 1
            out_file = None
            if self._out_dir is not None:
                video = osp.basename(osp.dirname(frame.img_path))
                mkdir_or_exist(osp.join(self._out_dir, video))
                out_file = osp.join(self._out_dir, video, osp.basename(frame.img_path))
            self._visualizer.add_datasample(
                osp.basename(frame.img_path) if self.show else 'test_img', self._image(frame),
                data_sample=frame, show=self.show, wait_time=self.wait_time,
                pred_score_thr=self.score_thr, out_file=out_file, step=self._test_index)
