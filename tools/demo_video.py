"""Run an SSGA model online over a video or a folder of frames and write an annotated mp4.

    python tools/demo_video.py CONFIG CHECKPOINT INPUT --out out.mp4 [--score-thr 0.3]
        [--device cpu] [--fps 10] [--delta 0.9] [--max-stages N] [--cfg-options k=v ...]

INPUT is a video file (anything OpenCV reads) or a folder of frames (.jpg/.jpeg/.png/.bmp,
taken in name order). Frames go one at a time through ``OnlineVideoDetector`` (the config's
test pipeline, the model's memory of past frames); detections above ``--score-thr`` are drawn
with mmdet's ``DetLocalVisualizer`` (classes and palette of the checkpoint's dataset, else the
config's), with an overlay of the detector's speed (mean over the frames so far of one
``step``: test pipeline + model, drawing excluded) and the stages the frame used. Written
with OpenCV's ``mp4v`` codec; headless (no window is opened).
"""
import argparse
import os
import os.path as osp
import time

import cv2
import numpy as np
import torch
from mmengine.config import DictAction
from mmengine.utils import ProgressBar

from mmdet.visualization import DetLocalVisualizer
from ssga_mmdet.apis import OnlineVideoDetector

IMAGE_EXTENSIONS = ('.jpg', '.jpeg', '.png', '.bmp')


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description='SSGA online video detection demo')
    parser.add_argument('config', help='SSGA config file')
    parser.add_argument('checkpoint', help='checkpoint file')
    parser.add_argument('input', help='video file or folder of frames')
    parser.add_argument('--out', required=True, help='output video (.mp4)')
    parser.add_argument('--score-thr', type=float, default=0.3, help='drawn score threshold')
    parser.add_argument('--device', default='cuda:0' if torch.cuda.is_available() else 'cpu')
    parser.add_argument('--fps', type=float,
                        help='output frame rate (default: the input video\'s, 10 for folders)')
    parser.add_argument('--delta', type=float, help='dynamic-stop threshold (default: the '
                        'model\'s)')
    parser.add_argument('--max-stages', type=int, help='at most this many stages')
    parser.add_argument('--cfg-options', nargs='+', action=DictAction,
                        help='override config settings, key=value')
    return parser.parse_args(argv)


class FrameSource:
    """Frames (BGR arrays) of a video file or an image folder, with count and frame rate."""

    def __init__(self, path: str):
        self.files = None
        if osp.isdir(path):
            self.files = sorted(osp.join(path, f) for f in os.listdir(path)
                                if f.lower().endswith(IMAGE_EXTENSIONS))
            if not self.files:
                raise FileNotFoundError(f'{path}: no {"/".join(IMAGE_EXTENSIONS)} frames')
            self.count, self.fps = len(self.files), None
        elif osp.isfile(path):
            self.capture = cv2.VideoCapture(path)
            if not self.capture.isOpened():
                raise OSError(f'OpenCV cannot read the video {path}')
            self.count = max(int(self.capture.get(cv2.CAP_PROP_FRAME_COUNT)), 0)
            self.fps = self.capture.get(cv2.CAP_PROP_FPS) or None
        else:
            raise FileNotFoundError(f'input not found: {path}')

    def __iter__(self):
        if self.files is not None:
            for file in self.files:
                image = cv2.imread(file, cv2.IMREAD_COLOR)
                if image is None:
                    raise OSError(f'cannot read image {file}')
                yield image
            return
        while True:
            ok, image = self.capture.read()
            if not ok:
                break
            yield image
        self.capture.release()


def draw_overlay(image: np.ndarray, text: str) -> np.ndarray:
    """``text`` in the top-left corner on a dark band, scaled to the frame."""
    scale = max(image.shape[1] / 640, 0.35)
    thickness = max(int(round(scale * 1.5)), 1)
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)
    cv2.rectangle(image, (0, 0), (w + 8, h + base + 8), (0, 0, 0), -1)
    cv2.putText(image, text, (4, h + 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255),
                thickness, cv2.LINE_AA)
    return image


def main(argv=None):
    args = parse_args(argv)
    source = FrameSource(args.input)
    detector = OnlineVideoDetector(args.config, args.checkpoint, args.device,
                                   args.cfg_options)
    if args.delta is not None:
        detector.delta = args.delta
    if args.max_stages is not None:
        detector.max_stages = args.max_stages
    visualizer = DetLocalVisualizer(name='ssga_demo_video')
    visualizer.dataset_meta = detector.dataset_meta

    out_dir = osp.dirname(osp.abspath(args.out))
    os.makedirs(out_dir, exist_ok=True)
    fps_out = args.fps or source.fps or 10.0
    writer, size = None, None
    progress = ProgressBar(source.count)
    seconds, frames = 0.0, 0
    for image in source:
        start = time.perf_counter()
        result = detector.step(image)
        if str(args.device).startswith('cuda'):
            torch.cuda.synchronize()
        seconds += time.perf_counter() - start
        frames += 1

        visualizer.add_datasample('frame', image[..., ::-1], data_sample=result,
                                  draw_gt=False, show=False, pred_score_thr=args.score_thr)
        drawn = np.ascontiguousarray(visualizer.get_image()[..., ::-1])
        draw_overlay(drawn, f'{frames / seconds:.1f} FPS ({args.device}) | '
                     f'stages {detector.stages_used}')
        if writer is None:
            size = (drawn.shape[1], drawn.shape[0])
            writer = cv2.VideoWriter(args.out, cv2.VideoWriter_fourcc(*'mp4v'), fps_out, size)
            if not writer.isOpened():
                raise OSError(f'OpenCV cannot write {args.out} with the mp4v codec')
        if (drawn.shape[1], drawn.shape[0]) != size:
            drawn = cv2.resize(drawn, size)
        writer.write(drawn)
        progress.update()
    if writer is None:
        raise RuntimeError(f'{args.input}: no frame could be read')
    writer.release()
    print(f'\n{frames} frames, detector {frames / seconds:.2f} FPS on {args.device}; '
          f'written to {args.out}')


if __name__ == '__main__':
    main()
