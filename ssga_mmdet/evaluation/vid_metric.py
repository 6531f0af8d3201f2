"""``VIDMetric``: the numbers a video-detection leaderboard reports, from one COCO-VID json.

Ground truth comes from ``ann_file`` (not from the data samples), so the same metric scores a
plain single-frame mmdet detector run with ``CocoDataset`` on the json (``DetDataSample``
predictions) and a video model (``TrackDataSample`` predictions). Reported, as fractions in
[0, 1] rounded to 3 decimals like mmdet's ``CocoMetric``:

* COCO protocol (pycocotools ``COCOeval``, official ``maxDets`` 1/10/100): mAP, AP50, AP75,
  APs/m/l and per-class AP.
* ImageNet VID protocol (``vid_ap``): VOC-style AP50 with the small-object rule, overall and
  per class.
* Motion speed (``motion_iou``): slow / medium / fast, GT boxes of the other bins ignored;
  COCO mAP/AP50/AP75 with COCOeval's ignore rule, VID AP50 with FGFA's.
* When the json's images carry ``degraded``: the same on degraded and on clean frames.
"""
import contextlib
import io
from collections import OrderedDict
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch
from mmengine.dist import all_gather_object
from mmengine.evaluator import BaseMetric
from mmengine.fileio import dump, get_local_path
from mmengine.logging import print_log
from mmengine.structures import BaseDataElement

from mmdet.datasets.api_wrappers import COCO, COCOeval
from mmdet.registry import METRICS
from .leaderboard import leaderboard_markdown, write_leaderboard
from .motion_iou import SPEED_BINS, motion_ious, speed_bin
from .vid_ap import image_matches, mean_ap, vid_average_precisions

COCO_STAT_NAMES = ('bbox_mAP', 'bbox_mAP_50', 'bbox_mAP_75', 'bbox_mAP_s', 'bbox_mAP_m',
                   'bbox_mAP_l')  # COCOeval.stats[:6], named as CocoMetric names them
CROWD = 'crowd'


@METRICS.register_module()
class VIDMetric(BaseMetric):
    """COCO-style, ImageNet-VID-style, motion-speed and degraded/clean box AP.

    Only the images that received a prediction are evaluated (an image with an empty
    prediction counts; one never predicted does not), so a subset or a sharded run is scored
    on what it covered; the log says how many of the json's images that was. Classes map to
    the json's categories by name; GT of other categories is left out, ``iscrowd`` GT is
    ignored by both protocols.

    Returned keys (with the prefix, e.g. ``vid/bbox_mAP``): ``bbox_mAP``, ``bbox_mAP_50``,
    ``bbox_mAP_75``, ``bbox_mAP_s``, ``bbox_mAP_m``, ``bbox_mAP_l``, ``vid_AP50``; per subset
    ``S`` in slow, medium, fast, clean, degraded (those with GT): ``bbox_mAP_S``,
    ``bbox_mAP_50_S``, ``bbox_mAP_75_S``, ``vid_AP50_S``; per class ``C`` with GT:
    ``C_bbox_AP``, ``C_vid_AP50``. mmdet's CocoMetric takes AP50..APl at up to 1000
    detections per image; the official 100 used here gives the same numbers whenever a
    detector keeps at most 100 (mmdet's test_cfg ``max_per_img=100``).

    Args:
        ann_file: COCO-VID json (mmtracking's format); the ground truth.
        format_only: only write ``<outfile_prefix>.bbox.json`` (COCO results format).
        outfile_prefix: where to write ``.bbox.json``, ``.leaderboard.md`` and
            ``.leaderboard.json``; nothing is written when None.
        backend_args: mmengine file backend arguments for reading ``ann_file``.
        collect_device: 'cpu' or 'gpu', for gathering results across ranks.
        prefix: metric-name prefix, ``'vid'`` by default (``vid/bbox_mAP``).
    """
    default_prefix: Optional[str] = 'vid'

    def __init__(self,
                 ann_file: str,
                 format_only: bool = False,
                 outfile_prefix: Optional[str] = None,
                 backend_args: Optional[dict] = None,
                 collect_device: str = 'cpu',
                 prefix: Optional[str] = None) -> None:
        super().__init__(collect_device=collect_device, prefix=prefix)
        if format_only and outfile_prefix is None:
            raise ValueError('format_only=True writes <outfile_prefix>.bbox.json: '
                             'set outfile_prefix')
        self.ann_file = ann_file
        self.format_only = format_only
        self.outfile_prefix = outfile_prefix
        with get_local_path(ann_file, backend_args=backend_args) as local_path, \
                contextlib.redirect_stdout(io.StringIO()):
            self._coco = COCO(local_path)
        self._has_tracks = any('instance_id' in a
                               for a in self._coco.dataset.get('annotations', []))
        self._motion_ious = None  # computed once, on first use

    # ------------------------------------------------------------------ collecting
    def process(self, data_batch: dict, data_samples: Sequence[dict]) -> None:
        """Keep the predictions of every evaluated frame.

        Args:
            data_samples: ``DetDataSample`` dicts (``img_id``, ``pred_instances`` with
                bboxes (N, 4) xyxy in original-image pixels, scores (N,), labels (N,) indices
                into ``dataset_meta['classes']``) or ``TrackDataSample`` dicts whose
                ``video_data_samples`` are such frames.
        """
        for sample in data_samples:
            for frame in _frames_to_evaluate(sample):
                self.results.append(self._prediction(frame))

    def evaluate(self, size: int) -> dict:
        # BaseMetric cuts the gathered results to `size`, the dataset length, which drops
        # frames for video datasets (length = number of videos, results = frames). Keep
        # them all instead; duplicates from sampler padding are removed by image id.
        return super().evaluate(sum(all_gather_object(len(self.results))))

    def _prediction(self, frame: dict) -> dict:
        img_id = int(frame['img_id'])
        if img_id not in self._coco.imgs:
            raise ValueError(f'{type(self).__name__}: prediction for image id {img_id}, '
                             f'which {self.ann_file} does not contain')
        pred = frame['pred_instances']
        bboxes = _numpy(pred['bboxes']).astype(np.float64).reshape(-1, 4)
        scores = _numpy(pred['scores']).astype(np.float64).reshape(-1)
        labels = _numpy(pred['labels']).astype(np.int64).reshape(-1)
        num_classes = len(self.dataset_meta['classes'])
        if labels.size and (labels.min() < 0 or labels.max() >= num_classes):
            raise ValueError(f'{type(self).__name__}: image {img_id} has predicted labels '
                             f'outside [0, {num_classes}) (dataset_meta has {num_classes} '
                             'classes)')
        if not len(bboxes) == len(scores) == len(labels):
            raise ValueError(f'image {img_id}: {len(bboxes)} boxes, {len(scores)} scores '
                             f'and {len(labels)} labels')
        return dict(img_id=img_id, bboxes=bboxes, scores=scores, labels=labels)

    # ------------------------------------------------------------------ computing
    def compute_metrics(self, results: List[dict]) -> Dict[str, float]:
        preds = _first_per_image(results)
        classes = list(self.dataset_meta['classes'])
        cat_ids = self._category_ids(classes)
        coco_results = _coco_results(preds, cat_ids)
        if self.outfile_prefix is not None:
            dump(coco_results, f'{self.outfile_prefix}.bbox.json')
        if self.format_only:
            print_log(f'results saved to {self.outfile_prefix}.bbox.json', logger='current')
            return OrderedDict()

        img_ids = [p['img_id'] for p in preds]
        subsets = self._subsets(img_ids)
        coco_dt = self._coco_results_api(coco_results)
        groups, gt_group = self._gt_groups(img_ids)
        matches = self._match(preds, cat_ids, groups, gt_group)

        summary = OrderedDict(ann_file=self.ann_file, num_images=len(img_ids),
                              num_images_in_ann_file=len(self._coco.imgs),
                              units='AP as a fraction of 1', subsets=OrderedDict())
        for name, (subset_ids, counted_group) in subsets.items():
            counted = np.array([_counts(g, counted_group) for g in groups])
            vid_ap, num_pos = vid_average_precisions([matches[i] for i in subset_ids],
                                                     counted, len(classes))
            if num_pos.sum() == 0:
                print_log(f'{type(self).__name__}: no GT box in subset "{name}", skipped',
                          logger='current')
                continue
            ignored = [a['id'] for i in subset_ids for a in self._coco.imgToAnns[i]
                       if not _counts(gt_group[a['id']], counted_group)]
            stats, coco_class_ap = _coco_ap(self._coco, coco_dt, subset_ids, cat_ids, ignored,
                                            by_size=name == 'all')
            summary['subsets'][name] = OrderedDict(
                num_images=len(subset_ids), num_gt_boxes=int(num_pos.sum()),
                **dict(zip(COCO_STAT_NAMES, stats)), vid_AP50=mean_ap(vid_ap),
                per_class=OrderedDict(
                    (cls, OrderedDict(num_gt_boxes=int(n), bbox_AP=float(c), vid_AP50=float(v)))
                    for cls, n, c, v in zip(classes, num_pos, coco_class_ap, vid_ap)))

        print_log('\n' + leaderboard_markdown(summary), logger='current')
        if self.outfile_prefix is not None:
            write_leaderboard(summary, self.outfile_prefix)
        return _flat_metrics(summary)

    def _category_ids(self, classes: List[str]) -> List[int]:
        """Category id of each class, by name (the json's order may differ)."""
        by_name = {}
        for cat in self._coco.dataset['categories']:
            if cat['name'] in by_name:
                raise ValueError(f'{self.ann_file}: two categories named {cat["name"]!r}')
            by_name[cat['name']] = cat['id']
        missing = [c for c in classes if c not in by_name]
        if missing:
            raise ValueError(f'classes {missing} of dataset_meta are not categories of '
                             f'{self.ann_file} (it has {sorted(by_name)})')
        return [by_name[c] for c in classes]

    def _subsets(self, img_ids: List[int]) -> 'OrderedDict[str, tuple]':
        """name -> (image ids, GT group that counts; None: all but crowd)."""
        subsets = OrderedDict(all=(img_ids, None))
        if self._has_tracks:
            for name in SPEED_BINS:
                subsets[name] = (img_ids, name)
        flagged = [i for i in img_ids if 'degraded' in self._coco.imgs[i]]
        if flagged and len(flagged) != len(img_ids):
            raise ValueError(f'{self.ann_file}: {len(flagged)} of the {len(img_ids)} '
                             'evaluated images carry "degraded", the others do not')
        if flagged:
            degraded = [i for i in img_ids if self._coco.imgs[i]['degraded']]
            subsets['clean'] = ([i for i in img_ids if not self._coco.imgs[i]['degraded']],
                                None)
            subsets['degraded'] = (degraded, None)
        return subsets

    def _gt_groups(self, img_ids: List[int]):
        """GT groups (speed bins when the json has tracks, plus crowd) and each box's group."""
        if self._has_tracks and self._motion_ious is None:
            self._motion_ious = motion_ious(self._coco.dataset['images'],
                                            self._coco.dataset['annotations'])
        groups = list(SPEED_BINS if self._motion_ious is not None else ('objects', ))
        gt_group = {}
        for img_id in img_ids:
            for ann in self._coco.imgToAnns[img_id]:
                gt_group[ann['id']] = CROWD if ann.get('iscrowd') else (
                    speed_bin(self._motion_ious[ann['id']])
                    if self._motion_ious is not None else groups[0])
        return groups + [CROWD], gt_group

    def _match(self, preds: List[dict], cat_ids: List[int], groups: List[str],
               gt_group: Dict[int, str]) -> dict:
        """image id -> ImageMatches (VID protocol) for every evaluated image."""
        label_of = {cat: i for i, cat in enumerate(cat_ids)}
        group_index = {g: i for i, g in enumerate(groups)}
        matches = {}
        for pred in preds:
            anns = [a for a in self._coco.imgToAnns[pred['img_id']]
                    if a['category_id'] in label_of]
            gt_boxes = np.array([[a['bbox'][0], a['bbox'][1], a['bbox'][0] + a['bbox'][2],
                                  a['bbox'][1] + a['bbox'][3]] for a in anns]).reshape(-1, 4)
            matches[pred['img_id']] = image_matches(
                pred['bboxes'], pred['scores'], pred['labels'], gt_boxes,
                [label_of[a['category_id']] for a in anns],
                [group_index[gt_group[a['id']]] for a in anns], len(groups))
        return matches

    def _coco_results_api(self, coco_results: List[dict]) -> COCO:
        with contextlib.redirect_stdout(io.StringIO()):
            if coco_results:
                return self._coco.loadRes([dict(r) for r in coco_results])
            # loadRes cannot take an empty list: build the empty result set by hand.
            empty = COCO()
            empty.dataset = dict(images=self._coco.dataset['images'], annotations=[],
                                 categories=self._coco.dataset['categories'])
            empty.createIndex()
            return empty


class _COCOevalIgnoring(COCOeval):
    """COCOeval that also ignores the given GT annotations.

    pycocotools resets every GT's ``ignore`` to its ``iscrowd`` in ``_prepare``, so the flag
    cannot come through the json; it is set here, on copies, after that reset. An ignored
    GT then behaves as COCOeval's own ignored boxes do: a detection matched to it (only when
    no counted GT is left to match) is neither TP nor FP.
    """

    def __init__(self, coco_gt: COCO, coco_dt: COCO, ignored_ann_ids: Sequence[int]):
        super().__init__(coco_gt, coco_dt, 'bbox')
        self.ignored_ann_ids = frozenset(ignored_ann_ids)

    def _prepare(self):
        super()._prepare()
        for key, gts in self._gts.items():
            self._gts[key] = [dict(g, ignore=1) if g['id'] in self.ignored_ann_ids else g
                              for g in gts]


def _coco_ap(coco_gt: COCO, coco_dt: COCO, img_ids: List[int], cat_ids: List[int],
             ignored_ann_ids: Sequence[int], by_size: bool):
    """COCOeval's AP stats (mAP, AP50, AP75, and APs/m/l when ``by_size``) and per-class
    AP@[.5:.95] on some images (NaN: no GT)."""
    coco_eval = _COCOevalIgnoring(coco_gt, coco_dt, ignored_ann_ids)
    coco_eval.params.imgIds = list(img_ids)
    coco_eval.params.catIds = list(cat_ids)
    if not by_size:
        # the size ranges would cost 3 of COCOeval's 4 passes over the images
        coco_eval.params.areaRng = coco_eval.params.areaRng[:1]
        coco_eval.params.areaRngLbl = coco_eval.params.areaRngLbl[:1]
    with contextlib.redirect_stdout(io.StringIO()):
        coco_eval.evaluate()
        coco_eval.accumulate()
        coco_eval.summarize()
    # precision: (iou thr, recall, class, area range, max dets); area 'all', 100 dets
    precision = coco_eval.eval['precision'][:, :, :, 0, -1]
    class_ap = [float(p[p > -1].mean()) if (p > -1).any() else float('nan')
                for p in np.moveaxis(precision, 2, 0)]
    # COCOeval writes -1 where a stat has no GT (e.g. no small box): NaN here
    stats = coco_eval.stats[:6 if by_size else 3]
    return [float(s) if s > -1 else float('nan') for s in stats], class_ap


def _frames_to_evaluate(sample) -> List[dict]:
    """The frames of a data sample that carry predictions to evaluate, as dicts."""
    if isinstance(sample, BaseDataElement):
        sample = sample.to_dict()
    if 'video_data_samples' not in sample:
        return [sample]
    frames = [f.to_dict() if isinstance(f, BaseDataElement) else f
              for f in sample['video_data_samples']]
    if 'key_frames_inds' in sample:
        return [frames[i] for i in sample['key_frames_inds']]
    # As mmdet's CocoVideoMetric: a sample holding its whole video is evaluated on every
    # frame, otherwise it is a key frame (first) followed by its reference frames.
    if len(frames) == 1:
        return frames
    if 'ori_video_length' not in frames[0]:
        raise ValueError('a TrackDataSample with several frames needs `key_frames_inds` or '
                         'the frames\' `ori_video_length` to tell which frames to evaluate')
    return frames if frames[0]['ori_video_length'] == len(frames) else frames[:1]


def _counts(group: str, counted_group: Optional[str]) -> bool:
    """Whether GT of ``group`` count in a subset that counts ``counted_group``
    (None: every group but crowd)."""
    return group != CROWD and counted_group in (None, group)


def _first_per_image(results: List[dict]) -> List[dict]:
    """One prediction per image, sorted by image id (samplers pad with repeated images)."""
    unique = {}
    for result in results:
        unique.setdefault(result['img_id'], result)
    return [unique[i] for i in sorted(unique)]


def _coco_results(preds: List[dict], cat_ids: List[int]) -> List[dict]:
    """Predictions in COCO results format (bbox xywh)."""
    cat_ids = np.asarray(cat_ids)
    results = []
    for p in preds:
        xywh = np.concatenate([p['bboxes'][:, :2], p['bboxes'][:, 2:] - p['bboxes'][:, :2]], 1)
        results += [dict(image_id=p['img_id'], category_id=cat, bbox=box, score=score)
                    for box, score, cat in zip(xywh.tolist(), p['scores'].tolist(),
                                               cat_ids[p['labels']].tolist())]
    return results


def _flat_metrics(summary: dict) -> Dict[str, float]:
    """The returned metric dict, rounded like CocoMetric; subsets suffix their name.

    A COCO stat without GT (e.g. APs without small boxes) is -1, as CocoMetric reports it;
    classes without GT get no per-class key.
    """
    metrics = OrderedDict()
    for name, subset in summary['subsets'].items():
        suffix = '' if name == 'all' else f'_{name}'
        for stat in [k for k in COCO_STAT_NAMES if k in subset] + ['vid_AP50']:
            value = subset[stat]
            metrics[f'{stat}{suffix}'] = round(value, 3) if np.isfinite(value) else -1.0
    overall = summary['subsets'].get('all', dict(per_class={}))
    for cls, per_class in overall['per_class'].items():
        if per_class['num_gt_boxes']:
            metrics[f'{cls}_bbox_AP'] = round(per_class['bbox_AP'], 3)
            metrics[f'{cls}_vid_AP50'] = round(per_class['vid_AP50'], 3)
    return metrics


def _numpy(value) -> np.ndarray:
    return value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
