"""COCO-VID annotation files (mmtracking's format) as an mmdet video dataset.

What it adds to mmdet's ``BaseVideoDataset``, which SSGA's online memory needs:

- the frames of each video sorted by ``frame_id`` (``BaseVideoDataset`` keeps image-id
  order); repeated frame ids, and gaps unless ``allow_frame_gaps=True``, are errors;
- one training sample per *key frame* instead of one per video, so mmengine's
  ``DefaultSampler`` (and its distributed version) sees every key frame once an epoch.
  Key frames are the frames with ``is_vid_train_frame`` true where a frame carries that
  field (the FGFA / mmtracking 15-frames-per-video protocol), otherwise every frame, minus
  those that ``filter_cfg`` rejects. All frames stay in their video as reference frames;
- images without ``video_id`` (ImageNet DET, COCO) become one-frame videos, so VID and DET
  files can be mixed with mmengine's ``ConcatDataset``;
- skipped annotations (unknown category ids, boxes under one pixel, boxes outside their
  image) and listed videos without images are counted and reported in one warning.
"""
import logging
import os.path as osp
from collections import Counter
from typing import Any, List

import mmengine.fileio as fileio
import numpy as np
from mmengine.dataset import force_full_init
from mmengine.logging import print_log

from mmdet.datasets import BaseVideoDataset
from mmdet.datasets.api_wrappers import COCO
from mmdet.registry import DATASETS
from .vid_annotation_check import frame_id_problems


@DATASETS.register_module()
class CocoVIDDataset(BaseVideoDataset):
    """Generic COCO-VID dataset for online video detection.

    Args:
        allow_frame_gaps (bool): accept videos whose frame ids skip values (e.g. sparsely
            annotated videos). Off by default: references are meant to be the frames just
            before the key frame.
        filter_cfg (dict, optional): training key-frame filter with ``filter_empty_gt``
            (default True: a key frame needs at least one annotation of the classes) and
            ``min_size`` (default 0: smallest accepted image side). Ignored in test mode.
        Other arguments are those of ``BaseVideoDataset`` / mmengine's ``BaseDataset``.
        ``metainfo['classes']`` picks and orders the classes by name; when it is absent the
        file's categories are used in category-id order.

    Indexing: ``len(dataset)`` and ``dataset[i]`` count key frames in training and videos
    in test mode (as ``BaseVideoDataset``; ``TrackImgSampler`` then asks for
    ``(video_index, frame_index)`` pairs, one frame at a time, videos in order).

    Data info of a video, what the pipeline receives (training adds ``key_frame_inds``, the
    positions of the video's key frames, and ``key_frame_id``, the position of this sample's
    key frame, for the frame sampler)::

        dict(video_id=int, video_length=int, images=[frame info, ...] (sorted by frame_id),
             sample_idx=int[, key_frame_inds=[int, ...], key_frame_id=int])

    Frame info: every field of the json image (``id, file_name, height, width, frame_id``
    and extras such as ``is_vid_train_frame``, ``degraded``, ``degradation``) plus
    ``img_id``, ``img_path``, ``video_id`` and ``instances``: a list of
    ``dict(bbox=[x1, y1, x2, y2], bbox_label, ignore_flag, instance_id[, mask])``.
    ``instance_id`` is the json's, or ``-(k + 1)`` for the k-th annotation of an image that
    has none (negative ids never collide with real tracks). DET images get ``frame_id=0``.
    """

    METAINFO = dict(classes=None)

    def __init__(self, *args, allow_frame_gaps: bool = False, **kwargs):
        self.allow_frame_gaps = allow_frame_gaps
        self._key_frames = np.zeros((0, 2), dtype=np.int64)
        super().__init__(*args, **kwargs)

    # ----------------------------------------------------------------- loading
    def load_data_list(self) -> List[dict]:
        with fileio.get_local_path(self.ann_file, backend_args=self.backend_args) as path:
            coco = COCO(path)
        for key in ('images', 'categories'):
            if not isinstance(coco.dataset.get(key), list):
                raise ValueError(f'{self.ann_file}: no "{key}" list')
        self._check_unique_ids(coco)
        self._resolve_classes(coco)
        self._file_cat_ids = {cat['id'] for cat in coco.dataset['categories']}
        self.skipped_annotations = Counter()
        self._unknown_cat_ids = set()
        images = coco.dataset['images']
        # Stills need video ids that cannot clash with the file's own.
        next_video_id = max((img['video_id'] for img in images if 'video_id' in img),
                            default=0) + 1
        videos = {}
        for img in images:
            if 'video_id' in img:
                video_id = img['video_id']
                if 'frame_id' not in img:
                    raise ValueError(f'{self.ann_file}: image {img["id"]} of video '
                                     f'{video_id} has no frame_id')
            else:
                video_id, next_video_id = next_video_id, next_video_id + 1
            ann_ids = coco.get_ann_ids(img_ids=[img['id']])
            info = self.parse_data_info(
                dict(raw_img_info=dict(img), raw_ann_info=coco.load_anns(ann_ids)))
            info['video_id'] = video_id
            info.setdefault('frame_id', 0)
            videos.setdefault(video_id, []).append(info)
        data_list = []
        for video_id, frames in videos.items():
            frames.sort(key=lambda f: f['frame_id'])
            self._check_frame_ids(video_id, [f['frame_id'] for f in frames])
            data_list.append(
                dict(video_id=video_id, images=frames, video_length=len(frames)))
        listed = [v['id'] for v in coco.dataset.get('videos') or [] if 'id' in v]
        self.empty_videos = sorted(set(listed) - set(videos))
        self._warn_skipped()
        return data_list

    def _warn_skipped(self) -> None:
        """One warning for what loading skipped: annotations by reason (``ignore: true``
        ones and those of categories left out of ``metainfo['classes']`` are not counted:
        they are skipped on purpose) and videos of the ``videos`` list without images."""
        parts = []
        skipped = self.skipped_annotations
        if skipped['unknown category']:
            parts.append(f'{skipped["unknown category"]} with category ids not in the file\'s '
                         f'categories {sorted(self._unknown_cat_ids)[:10]}')
        if skipped['size']:
            parts.append(f'{skipped["size"]} with zero or negative size (w or h < 1 pixel)')
        if skipped['outside']:
            parts.append(f'{skipped["outside"]} outside their image')
        if parts:
            print_log(f'{self.ann_file}: skipped {sum(skipped.values())} annotations: '
                      + ', '.join(parts), 'current', level=logging.WARNING)
        if self.empty_videos:
            print_log(f'{self.ann_file}: {len(self.empty_videos)} videos of "videos" have no '
                      f'images, skipped: ids {self.empty_videos[:10]}', 'current',
                      level=logging.WARNING)

    def _check_unique_ids(self, coco: COCO) -> None:
        # pycocotools indexes by id, so a repeated id would silently drop data.
        for key, index in (('images', coco.imgs), ('annotations', coco.anns)):
            if len(coco.dataset.get(key, [])) != len(index):
                seen, repeated = set(), set()
                for item in coco.dataset[key]:
                    (repeated if item['id'] in seen else seen).add(item['id'])
                raise ValueError(f'{self.ann_file}: repeated {key[:-1]} ids '
                                 f'{sorted(repeated)[:10]}')

    def _resolve_classes(self, coco: COCO) -> None:
        """Sets ``self.cat_ids`` / ``self.cat2label`` with labels in metainfo class order."""
        cats = sorted(coco.dataset['categories'], key=lambda c: c['id'])
        by_name = {}
        for cat in cats:
            if cat['name'] in by_name:
                raise ValueError(f'{self.ann_file}: category name {cat["name"]!r} is used '
                                 f'by ids {by_name[cat["name"]]} and {cat["id"]}')
            by_name[cat['name']] = cat['id']
        if self._metainfo.get('classes') is None:
            self._metainfo['classes'] = tuple(cat['name'] for cat in cats)
        classes = self._metainfo['classes']
        missing = [name for name in classes if name not in by_name]
        if missing:
            raise ValueError(f'{self.ann_file}: classes {missing} of the dataset metainfo '
                             f'are not among the file\'s categories {list(by_name)}')
        # By name, not by the file's category order (mmdet's get_cat_ids keeps file order).
        self.cat_ids = [by_name[name] for name in classes]
        self.cat2label = {cat_id: label for label, cat_id in enumerate(self.cat_ids)}

    def _check_frame_ids(self, video_id: int, frame_ids: List[int]) -> None:
        repeated, missing = frame_id_problems(frame_ids)
        if repeated:
            raise ValueError(f'{self.ann_file}: video {video_id} has repeated frame_id '
                             f'{repeated[0]}' + (f' (also {repeated[1:10]})'
                                                 if len(repeated) > 1 else ''))
        if missing and not self.allow_frame_gaps:
            raise ValueError(
                f'{self.ann_file}: video {video_id} has no frame_id {missing[0]} '
                f'({len(missing)} missing between {frame_ids[0]} and {frame_ids[-1]}); '
                'online memory expects consecutive frames (allow_frame_gaps=True accepts '
                'gaps)')

    def parse_data_info(self, raw_data_info: dict) -> dict:
        """Frame info of one image (fields in the class docstring).

        Same box rules as ``BaseVideoDataset.parse_data_info`` (boxes outside the image,
        under one pixel or of unknown classes are skipped, counted in
        ``skipped_annotations`` by reason and reported by ``load_data_list``), but a json
        ``instance_id`` of 0 is kept: mmdet treats it as missing.
        """
        skipped = getattr(self, 'skipped_annotations', Counter())
        file_cat_ids = getattr(self, '_file_cat_ids', None)
        img = raw_data_info['raw_img_info']
        info = dict(img, img_id=img['id'])
        prefix = self.data_prefix.get('img_path')
        info['img_path'] = osp.join(prefix, img['file_name']) if prefix else img['file_name']
        instances = []
        for k, ann in enumerate(raw_data_info['raw_ann_info']):
            if ann.get('ignore', False):
                continue
            if ann['category_id'] not in self.cat2label:
                if file_cat_ids is not None and ann['category_id'] not in file_cat_ids:
                    skipped['unknown category'] += 1
                    self._unknown_cat_ids.add(ann['category_id'])
                continue
            x1, y1, w, h = ann['bbox']
            if ann.get('area', w * h) <= 0 or w < 1 or h < 1:
                skipped['size'] += 1
                continue
            inter_w = max(0, min(x1 + w, img['width']) - max(x1, 0))
            inter_h = max(0, min(y1 + h, img['height']) - max(y1, 0))
            if inter_w * inter_h == 0:
                skipped['outside'] += 1
                continue
            instance = dict(
                bbox=[x1, y1, x1 + w, y1 + h],
                bbox_label=self.cat2label[ann['category_id']],
                ignore_flag=int(bool(ann.get('iscrowd', False))),
                instance_id=ann.get('instance_id', -(k + 1)))
            if ann.get('segmentation'):
                instance['mask'] = ann['segmentation']
            instances.append(instance)
        info['instances'] = instances
        return info

    # ------------------------------------------------------------- key frames
    def filter_data(self) -> List[dict]:
        """Marks the key frames of every video (``key_frame_inds``) in training; drops no
        frame, since non-key frames are still needed as references."""
        if self.test_mode:
            return self.data_list
        cfg = self.filter_cfg or {}
        need_gt, min_size = cfg.get('filter_empty_gt', True), cfg.get('min_size', 0)
        num_frames = num_keys = 0
        for video in self.data_list:
            video['key_frame_inds'] = [
                i for i, frame in enumerate(video['images'])
                if frame.get('is_vid_train_frame', True)
                and (frame['instances'] or not need_gt)
                and min(frame['width'], frame['height']) >= min_size]
            num_frames += len(video['images'])
            num_keys += len(video['key_frame_inds'])
        print_log(f'{self.ann_file}: {num_keys} key frames out of {num_frames} frames in '
                  f'{len(self.data_list)} videos', 'current')
        return self.data_list

    def full_init(self) -> None:
        if self._fully_initialized:
            return
        super().full_init()
        self._index_key_frames()

    def _index_key_frames(self) -> None:
        # (video index, frame index) per training sample; a numpy array rather than a
        # list of tuples so dataloader workers share it without copy-on-access.
        if self.test_mode:
            return
        pairs = [(v, f) for v in range(self.num_videos)
                 for f in self.get_video_info(v)['key_frame_inds']]
        self._key_frames = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)

    def get_subset_(self, indices) -> None:
        """Keeps the videos at ``indices`` (video indices, also in training)."""
        super().get_subset_(indices)
        self._index_key_frames()

    def get_subset(self, indices) -> 'CocoVIDDataset':
        """Copy holding the videos at ``indices`` (video indices, also in training)."""
        subset = super().get_subset(indices)
        subset._index_key_frames()
        return subset

    # ---------------------------------------------------------------- indexing
    @property
    @force_full_init
    def num_videos(self) -> int:
        return super().__len__()

    @force_full_init
    def __len__(self) -> int:
        return self.num_videos if self.test_mode else len(self._key_frames)

    def get_video_info(self, video_idx: int) -> dict:
        """Data info of the video at ``video_idx`` (0 <= video_idx < num_videos)."""
        if not 0 <= video_idx < self.num_videos:
            hint = ('' if self.test_mode else '; in training the dataset is indexed by key '
                    'frame: use DefaultSampler, not TrackImgSampler')
            raise IndexError(f'{self.ann_file}: video index {video_idx} out of range '
                             f'({self.num_videos} videos){hint}')
        return BaseVideoDataset.get_data_info(self, int(video_idx))

    @force_full_init
    def get_data_info(self, idx: int) -> dict:
        """Training: the key frame's video with ``key_frame_id`` set; test: the video."""
        if self.test_mode:
            return self.get_video_info(idx)
        video_idx, frame_idx = self._key_frames[idx].tolist()
        info = self.get_video_info(video_idx)
        info['key_frame_id'] = frame_idx
        info['sample_idx'] = idx if idx >= 0 else len(self) + idx
        return info

    def prepare_data(self, idx) -> Any:
        if self.test_mode:
            return super().prepare_data(idx)
        if not isinstance(idx, (int, np.integer)):
            raise TypeError(f'training samples are key frames indexed by int, got {idx!r} '
                            '(TrackImgSampler is for test mode)')
        return self.pipeline(self.get_data_info(idx))

    def get_cat_ids(self, idx) -> List[int]:
        """Labels of training sample ``idx``'s key frame (ClassBalancedDataset); in test
        mode as ``BaseVideoDataset`` (a video index or a (video, frame) pair)."""
        if self.test_mode:
            return super().get_cat_ids(idx)
        info = self.get_data_info(idx)
        frame = info['images'][info['key_frame_id']]
        return [instance['bbox_label'] for instance in frame['instances']]

    def get_len_per_video(self, idx: int) -> int:
        return self.get_video_info(idx)['video_length']

    @property
    def num_all_imgs(self) -> int:
        return sum(self.get_len_per_video(v) for v in range(self.num_videos))
