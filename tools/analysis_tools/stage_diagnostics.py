"""Where does an SSGA stage's change come from: the class split of the foreground, or the
objectness (how much background objects score)? And does it generalize (run it on the
train split too and compare)?

    python tools/analysis_tools/stage_diagnostics.py CONFIG CHECKPOINT [--data-root DIR]
        [--ann-file FILE] [--max-videos N] [--out FILE.json] [--cfg-options k=v ...]

The model runs online on CPU over the videos of ``test_dataloader`` (frame by frame in video
order, memory reset per video, as ``SSGAVideoDetector.detect_frame`` does) but with
``delta=None``, so every stage runs on every frame. For the base (C_0, B_0) and each stage
i (its logits, boxes B_i) it keeps the class probabilities (``adapter.class_probs``:
softmax with background last for two-stage heads, sigmoid for DETR-family ones) of the
frame's objects. Objects are labelled once, by their base box B_0 against the GT of the
annotation json: foreground (IoU >= 0.5 with a GT box, its class) or background (IoU < 0.3
with every GT); so every stage is judged on the same objects. Per stage, split into
all / degraded / clean frames (the json's boolean ``degraded`` per image), and the clean
frames once more by their past: ``clean, clean past`` (none of the frames the model's memory
holds for it, the previous ``memory.capacity`` of its video, is degraded) and ``clean,
degraded past`` (at least one is: the stages then read a degraded neighbour for a sharp
current frame):

- acc, p_gt: class accuracy (argmax over the foreground classes == GT class) and mean
  probability of the GT class over the foreground objects: the class split;
- bg_max: mean largest foreground probability over the background objects: objectness;
- AP50*: a diagnostic detection AP at IoU 0.5 from those probabilities (per class: scores >
  0.05, NMS at IoU 0.5 on that stage's boxes, greedy matching highest score first, AP =
  sum of the precision at each TP / #GT, mean over classes with GT). It is not COCO's
  interpolated AP (nor VIDMetric's): compare it between stages, not with reported numbers.

For a softmax head with a background class (two-stage) a last stage's probabilities factor
into objectness (the sum of its foreground probabilities, 1 - background) times a class split
(the probabilities over that sum); two more rows swap one factor for the base's, on the last
stage's boxes: ``sL obj, base split`` and ``base obj, sL split``. They tell whether a stage's
change of AP50* comes from what it says is an object or from which class it picks.

``--ann-file`` (absolute, or relative to the working directory or to ``--data-root``) and
``--data-root`` override ``test_dataloader.dataset``; ``--max-videos N`` keeps N videos spread
evenly over the split (for the train split).
"""
import argparse
import json
import os
import os.path as osp
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np
import torch
from mmdet.evaluation.functional import bbox_overlaps
from mmengine.config import Config, DictAction
from mmengine.logging import print_log
from mmengine.registry import init_default_scope
from mmengine.utils import ProgressBar

FG_IOU, BG_IOU = 0.5, 0.3
SCORE_THR, NMS_IOU, MATCH_IOU = 0.05, 0.5, 0.5
# which frames a split keeps, from a frame's ground truth (``load_gts``)
SPLITS = {
    'all': lambda gt: True,
    'degraded': lambda gt: gt['degraded'] is True,
    'clean': lambda gt: gt['degraded'] is False,
    'clean, clean past': lambda gt: gt['degraded'] is False and gt.get('degraded_past') is False,
    'clean, degraded past': lambda gt: (gt['degraded'] is False
                                        and gt.get('degraded_past') is True),
}
AP_NOTE = ('AP50* is a diagnostic: per class scores > 0.05, NMS 0.5, greedy matching at IoU '
           '0.5, AP = sum(precision at TPs) / #GT, mean over classes with GT; not COCO\'s '
           'interpolated AP: compare stages with each other only')


# ---------------------------------------------------------------------------- recording
def stage_names(num_stages: int) -> List[str]:
    return ['base'] + [f's{i + 1}' for i in range(num_stages)]


@torch.no_grad()
def record_frame(model, image: torch.Tensor, data_sample, num_classes: int) -> dict:
    """One frame (1, 3, H, W preprocessed) through the base and every stage, with the
    model's memory of the previous frames (``SSGAVideoDetector.refine_frame`` with
    ``delta=None``); the frame is then pushed to the memory. Returns ``img_id`` and, per
    stage (base first), ``probs`` (N, num_classes) foreground class probabilities and
    ``boxes`` (N, 4) x1y1x2y2 in original-image pixels (``scale_factor`` undone), of the
    frame's valid objects."""
    adapter, memory = model.adapter, model.memory
    meta = data_sample.metainfo
    video_id, frame_id = meta.get('video_id'), int(meta['frame_id'])
    memory.start_frame(video_id, frame_id)  # resets at a video boundary
    frame, current, outputs = model.refine_frame(image, data_sample, frame_id, delta=None)
    memory.push(current, frame_id)

    valid = frame.state.get('valid')
    keep = valid[0] if valid is not None else slice(None)
    scale = np.asarray(meta.get('scale_factor', (1.0, 1.0)), dtype=np.float64)
    scale = np.tile(scale[:2], 2)  # (w, h) -> (w, h, w, h)
    stages = [(frame.logits, frame.boxes_xyxy)] + [
        (out['logits'], adapter.to_xyxy(out['boxes'], frame)) for out in outputs]
    probs, boxes = [], []
    for logits, xyxy in stages:
        p = adapter.class_probs(logits)[0][keep][:, :num_classes]
        probs.append(p.float().cpu().numpy())
        boxes.append(xyxy[0][keep].float().cpu().numpy() / scale)
    return dict(img_id=meta.get('img_id'), video_id=video_id, frame_id=frame_id,
                probs=probs, boxes=boxes)


def record_video(model, frames: Iterable[Tuple[torch.Tensor, object]],
                 num_classes: int) -> List[dict]:
    """``record_frame`` over one video's (image, data_sample) pairs in frame order, starting
    from an empty memory."""
    model.memory.reset()
    return [record_frame(model, image, sample, num_classes) for image, sample in frames]


# ---------------------------------------------------------------------------- ground truth
def load_gts(ann_file: str,
             past_frames: int = 0) -> Tuple[Dict[int, dict], List[str], bool]:
    """img_id -> dict(boxes (G, 4) x1y1x2y2, labels (G,), degraded (bool or None),
    degraded_past) from a COCO-VID json (category ids -> class indices in sorted id order;
    crowd boxes dropped); also the class names and whether every image carries a boolean
    ``degraded``. ``degraded_past``: whether one of the ``past_frames`` images of the same video
    before this one (in frame order: what the frame memory holds when every frame is run) is
    degraded, False at a video's start; None with ``past_frames`` 0 or without ``degraded``
    on every image."""
    with open(ann_file) as f:
        data = json.load(f)
    cats = sorted(data['categories'], key=lambda c: c['id'])
    label = {c['id']: i for i, c in enumerate(cats)}
    gts = {}
    has_degraded = True
    for img in data['images']:
        deg = img.get('degraded')
        if not isinstance(deg, bool):
            has_degraded = False
        gts[img['id']] = dict(boxes=[], labels=[], degraded=deg)
    for ann in data['annotations']:
        if ann.get('iscrowd', 0) or ann['image_id'] not in gts:
            continue
        x, y, w, h = ann['bbox']
        gts[ann['image_id']]['boxes'].append([x, y, x + w, y + h])
        gts[ann['image_id']]['labels'].append(label[ann['category_id']])
    for gt in gts.values():
        gt['boxes'] = np.asarray(gt['boxes'], dtype=np.float64).reshape(-1, 4)
        gt['labels'] = np.asarray(gt['labels'], dtype=np.int64)
        gt['degraded_past'] = None
    if past_frames > 0 and has_degraded:
        videos = {}
        for img in data['images']:
            videos.setdefault(img.get('video_id'), []).append(img)
        for images in videos.values():  # the frames the memory holds: the previous ones run
            images.sort(key=lambda img: img.get('frame_id', 0))
            for i, img in enumerate(images):
                gts[img['id']]['degraded_past'] = any(
                    past['degraded'] for past in images[max(0, i - past_frames):i])
    return gts, [c['name'] for c in cats], has_degraded


# ---------------------------------------------------------------------------- metrics
def nms_keep(boxes: np.ndarray, scores: np.ndarray, iou_thr: float = NMS_IOU) -> np.ndarray:
    """Indices kept by mmcv.ops.nms, highest score first."""
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    from mmcv.ops import nms
    _, keep = nms(torch.as_tensor(boxes, dtype=torch.float32),
                  torch.as_tensor(scores, dtype=torch.float32), iou_thr)
    return keep.numpy()


def average_precision(dets: Sequence[Tuple[float, object, np.ndarray]],
                      gt_boxes: Dict[object, np.ndarray],
                      iou_thr: float = MATCH_IOU) -> Optional[float]:
    """Diagnostic AP of one class: ``dets`` (score, frame key, box), ``gt_boxes`` frame key ->
    (G, 4). Highest score first, a detection is a TP when the unmatched GT of its frame it
    overlaps most has IoU >= ``iou_thr`` (that GT is then matched); AP = sum of the precision
    at each TP / #GT. None without GT."""
    num_gt = sum(len(b) for b in gt_boxes.values())
    if num_gt == 0:
        return None
    matched = {k: np.zeros(len(b), dtype=bool) for k, b in gt_boxes.items()}
    order = sorted(range(len(dets)), key=lambda i: -dets[i][0])
    tp = ap = 0.0
    for rank, i in enumerate(order, 1):
        _, key, box = dets[i]
        gts = gt_boxes.get(key)
        if gts is None or not len(gts):
            continue
        iou = bbox_overlaps(box[None], gts)[0]
        iou[matched[key]] = -1
        j = int(iou.argmax())
        if iou[j] >= iou_thr:
            matched[key][j] = True
            tp += 1
            ap += tp / rank
    return ap / num_gt


def objectness_swaps(records: Sequence[dict]) -> Tuple[List[str], List[dict]]:
    """Names of the two swapped rows and records whose stages are [base, last stage's
    objectness x base class split, base objectness x last stage's class split], all on the
    last stage's boxes (softmax probabilities: the foreground ones sum to at most 1)."""
    last = stage_names(len(records[0]['probs']) - 1)[-1]

    def factors(p):
        objectness = p.sum(1, keepdims=True)
        return objectness, p / np.maximum(objectness, 1e-12)
    swapped = []
    for r in records:
        (obj0, split0), (obj_l, split_l) = factors(r['probs'][0]), factors(r['probs'][-1])
        swapped.append(dict(r, probs=[r['probs'][0], obj_l * split0, obj0 * split_l],
                            boxes=[r['boxes'][0], r['boxes'][-1], r['boxes'][-1]]))
    return [f'{last} obj, base split', f'base obj, {last} split'], swapped


def summarize(records: Sequence[dict], gts: Dict[object, dict], num_classes: int,
              split_names: Sequence[str] = ('all', 'degraded', 'clean'),
              swaps: bool = False) -> dict:
    """records (``record_frame``'s, all with the same number of stages), gts (``load_gts``)
    -> {split: {stage: metrics}}; a split is left out when it has no frame, degraded/clean
    when ``degraded`` is unknown. With ``swaps`` (softmax heads) also the two rows of
    ``objectness_swaps``."""
    if not records:
        raise ValueError('no frames recorded')
    names = stage_names(len(records[0]['probs']) - 1)
    swap_names, swapped = objectness_swaps(records) if swaps else ([], records)
    splits = {}
    for split in split_names:
        keep = [i for i, r in enumerate(records) if SPLITS[split](gts[r['img_id']])]
        if keep:
            picked, other = [records[i] for i in keep], [swapped[i] for i in keep]
            splits[split] = {name: _stage_metrics(picked, gts, s, num_classes)
                             for s, name in enumerate(names)}
            splits[split].update({name: _stage_metrics(other, gts, s, num_classes)
                                  for s, name in enumerate(swap_names, 1)})
    return splits


def _stage_metrics(records: Sequence[dict], gts: Dict[object, dict], stage: int,
                   num_classes: int) -> dict:
    correct, p_gt, bg_max = [], [], []
    dets = [[] for _ in range(num_classes)]
    for r in records:
        gt = gts[r['img_id']]
        base_boxes, probs, boxes = r['boxes'][0], r['probs'][stage], r['boxes'][stage]
        if len(base_boxes):
            iou = bbox_overlaps(base_boxes, gt['boxes'])
            best = iou.max(1) if iou.shape[1] else np.zeros(len(base_boxes))
            fg = best >= FG_IOU
            bg = best < BG_IOU
            if fg.any():
                labels = gt['labels'][iou[fg].argmax(1)]
                correct.extend(probs[fg].argmax(1) == labels)
                p_gt.extend(probs[fg][np.arange(len(labels)), labels])
            if bg.any():
                bg_max.extend(probs[bg].max(1))
        for c in range(num_classes):
            scores = probs[:, c]
            idx = np.nonzero(scores > SCORE_THR)[0]
            keep = idx[nms_keep(boxes[idx], scores[idx])]
            dets[c].extend((float(scores[k]), r['img_id'], boxes[k]) for k in keep)
    aps = []
    for c in range(num_classes):
        gt_c = {r['img_id']: gts[r['img_id']]['boxes'][gts[r['img_id']]['labels'] == c]
                for r in records}
        aps.append(average_precision(dets[c], gt_c))
    valid_aps = [a for a in aps if a is not None]
    mean = lambda x: float(np.mean(x)) if len(x) else float('nan')  # noqa: E731
    return dict(acc=mean(np.asarray(correct, dtype=np.float64)), p_gt=mean(p_gt),
                num_fg=len(correct), bg_max=mean(bg_max), num_bg=len(bg_max),
                ap50=mean(valid_aps), ap50_per_class=aps, num_frames=len(records))


def format_table(summary: dict) -> str:
    lines = []
    for split, stages in summary.items():
        first = next(iter(stages.values()))
        lines.append(f'[{split}] {first["num_frames"]} frames, {first["num_fg"]} fg objects '
                     f'(B_0 IoU >= {FG_IOU}), {first["num_bg"]} bg objects (IoU < {BG_IOU})')
        width = max(6, *map(len, stages))
        lines.append(f'  {"stage":<{width}}{"acc":>8}{"p_gt":>8}{"bg_max":>8}{"AP50*":>8}')
        for name, m in stages.items():
            lines.append(f'  {name:<{width}}{100 * m["acc"]:>8.2f}{m["p_gt"]:>8.4f}'
                         f'{m["bg_max"]:>8.4f}{100 * m["ap50"]:>8.2f}')
    lines.append('acc: % of fg objects whose argmax foreground class is the GT class; p_gt: '
                 'mean GT-class probability (fg); bg_max: mean largest foreground probability '
                 '(bg objects)')
    lines.append(AP_NOTE)
    return '\n'.join(lines)


# ---------------------------------------------------------------------------- CLI
def parse_args(argv=None):
    parser = argparse.ArgumentParser(description='Per-stage class split / objectness / AP50 '
                                     'diagnostics of an SSGA model')
    parser.add_argument('config', help='SSGA config file')
    parser.add_argument('checkpoint', help='checkpoint file')
    parser.add_argument('--data-root', help='overrides test_dataloader.dataset.data_root')
    parser.add_argument('--ann-file', help='annotation json (absolute, or relative to the '
                        'working directory or to the data root)')
    parser.add_argument('--max-videos', type=int, help='keep N videos spread evenly')
    parser.add_argument('--out', help='write the summary as JSON')
    parser.add_argument('--cfg-options', nargs='+', action=DictAction,
                        help='overrides merged into the config')
    args = parser.parse_args(argv)
    if args.max_videos is not None and args.max_videos < 1:
        parser.error('--max-videos must be >= 1')
    return args


def resolve_ann_file(ann_file: str, data_root: Optional[str]) -> str:
    if osp.isabs(ann_file):
        return ann_file
    if osp.isfile(ann_file) or not data_root:
        return osp.abspath(ann_file)
    return osp.abspath(osp.join(data_root, ann_file))


def load_model(cfg: Config, checkpoint: str):
    from mmengine.runner import load_checkpoint
    from mmdet.registry import MODELS
    if not osp.isfile(checkpoint):
        raise SystemExit(f'checkpoint not found: {checkpoint}')
    model = MODELS.build(cfg.model)
    if not hasattr(model, 'ssga_head'):
        raise SystemExit(f'{type(model).__name__} is not an SSGAVideoDetector (no ssga_head)')
    try:
        ckpt = load_checkpoint(model, checkpoint, map_location='cpu', strict=False,
                               revise_keys=[(r'^module\.', '')])
    except Exception as err:  # noqa: BLE001  (any unreadable / mismatched file)
        raise SystemExit(f'checkpoint {checkpoint} does not load into this config\'s model: '
                         f'{type(err).__name__}: {err}') from err
    state = ckpt.get('state_dict', ckpt) if isinstance(ckpt, dict) else {}
    missing = [k for k in model.state_dict() if k.startswith('ssga_head.') and k not in state]
    if missing:
        raise SystemExit(f'checkpoint {checkpoint} has no weights for {len(missing)} SSGA head '
                         f'entries (e.g. {missing[0]}): not an SSGA checkpoint of this config')
    return model.eval()


def build_dataloader(cfg: Config, ann_file: str, max_videos: Optional[int]):
    from mmengine.runner import Runner
    loader_cfg = cfg.test_dataloader.copy()
    loader_cfg.update(batch_size=1, num_workers=0, persistent_workers=False)
    loader_cfg.dataset.ann_file = ann_file
    if max_videos is not None:
        with open(ann_file) as f:
            num_videos = len(json.load(f).get('videos', []))
        if max_videos < num_videos:
            loader_cfg.dataset.indices = sorted(
                {int(i) for i in np.linspace(0, num_videos - 1, max_videos).round()})
    return Runner.build_dataloader(loader_cfg)


def run(model, dataloader, num_classes: int) -> List[dict]:
    """Every frame of the dataloader (batch 1, video order) recorded; the memory resets at
    each video boundary (``FrameMemory.start_frame``) and once at the start."""
    model.memory.reset()
    records = []
    bar = ProgressBar(len(dataloader))
    for data in dataloader:
        data = model.data_preprocessor(data, False)
        inputs, tracks = data['inputs'], data['data_samples']
        for t in range(len(tracks[0])):
            records.append(record_frame(model, inputs[0, t:t + 1], tracks[0][t], num_classes))
        bar.update()
    print()
    return records


def main(argv=None):
    args = parse_args(argv)
    cfg = Config.fromfile(args.config)
    if args.cfg_options:
        cfg.merge_from_dict(args.cfg_options)
    init_default_scope(cfg.get('default_scope', 'mmdet'))
    if cfg.get('custom_imports'):
        from mmengine.utils import import_modules_from_strings
        import_modules_from_strings(**cfg.custom_imports)
    dataset_cfg = cfg.test_dataloader.dataset
    if args.data_root:
        dataset_cfg.data_root = args.data_root
    ann_file = resolve_ann_file(args.ann_file or dataset_cfg.ann_file, dataset_cfg.get('data_root'))
    if not osp.isfile(ann_file):
        raise SystemExit(f'annotation file not found: {ann_file}')
    model = load_model(cfg, args.checkpoint)
    gts, classes, has_degraded = load_gts(ann_file, past_frames=model.memory.capacity)
    if not has_degraded:
        print_log(f'{ann_file}: not every image has a boolean "degraded"; only the "all" '
                  f'split is reported', logger='current', level=30)
    dataloader = build_dataloader(cfg, ann_file, args.max_videos)
    records = run(model, dataloader, len(classes))
    missing = {r['img_id'] for r in records} - set(gts)
    if missing:
        raise SystemExit(f'{len(missing)} recorded frames have no image in {ann_file}')
    softmax = model.adapter.cls_out_channels == len(classes) + 1  # background column last
    summary = summarize(records, gts, len(classes),
                        tuple(SPLITS) if has_degraded else ('all', ), swaps=softmax)
    print(f'{args.config} | {args.checkpoint} | {ann_file} | '
          f'{len({r["video_id"] for r in records})} videos')
    print(format_table(summary))
    if args.out:
        os.makedirs(osp.dirname(osp.abspath(args.out)), exist_ok=True)
        with open(args.out, 'w') as f:
            json.dump(dict(config=args.config, checkpoint=args.checkpoint, ann_file=ann_file,
                           classes=classes, note=AP_NOTE, fg_iou=FG_IOU, bg_iou=BG_IOU,
                           splits=summary), f, indent=2)
        print(f'written to {args.out}')
    return summary


if __name__ == '__main__':
    main()
