"""Validation of COCO-VID annotation files (mmtracking's format).

The dataset and the converters rely on the same rules, so they live here once:
``frame_id_problems`` is what ``CocoVIDDataset`` enforces when it loads a file, and
``check_vid_annotations`` is the full audit behind ``tools/misc/check_vid_annotations.py``.
"""
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from typing import Dict, List, Sequence, Tuple


def frame_id_problems(frame_ids: Sequence[int]) -> Tuple[List[int], List[int]]:
    """Repeated and missing frame ids of one video.

    Returns ``(repeated, missing)``, both sorted: ids that occur more than once, and ids
    between the smallest and the largest that do not occur (online memory assumes that the
    frames of a video are consecutive).
    """
    counts = Counter(frame_ids)
    repeated = sorted(f for f, n in counts.items() if n > 1)
    missing = []
    if counts:
        missing = sorted(set(range(min(counts), max(counts) + 1)) - set(counts))
    return repeated, missing


@dataclass
class ClassSummary:
    """Per-class counts: ``boxes`` (non-crowd annotations), ``crowd`` (iscrowd
    annotations), ``instances`` (distinct instance ids), ``videos`` (videos it occurs in)."""
    boxes: int = 0
    crowd: int = 0
    instances: int = 0
    videos: int = 0


@dataclass
class VidAnnotationReport:
    """Result of ``check_vid_annotations``: ``problems`` (one readable line each; empty when
    the file is sound), video/frame counts and a ``ClassSummary`` per category name."""
    num_videos: int = 0
    num_frames: int = 0
    num_single_images: int = 0
    classes: Dict[str, ClassSummary] = field(default_factory=dict)
    problems: List[str] = field(default_factory=list)


def _duplicates(ids) -> List:
    """Ids that occur more than once (a missing id, None, is reported separately)."""
    return sorted(i for i, n in Counter(i for i in ids if i is not None).items() if n > 1)


def _box_problem(bbox, image) -> str:
    """Why ``bbox`` ([x, y, w, h]) is unusable in ``image``, or '' when it is fine."""
    if not (isinstance(bbox, (list, tuple)) and len(bbox) == 4
            and all(isinstance(v, (int, float)) for v in bbox)):
        return f'bbox {bbox!r} is not 4 numbers [x, y, w, h]'
    x, y, w, h = bbox
    if w <= 0 or h <= 0:
        return f'empty bbox {list(bbox)} (w or h <= 0)'
    width, height = image.get('width'), image.get('height')
    if width is not None and height is not None and (
            x < 0 or y < 0 or x + w > width or y + h > height):
        return f'bbox {list(bbox)} is outside the {width}x{height} image'
    return ''


def _check_images(images, video_ids, report) -> None:
    for dup in _duplicates(img.get('id') for img in images):
        report.problems.append(f'image id {dup} is used by several images')
    if any('id' not in img for img in images):
        report.problems.append('some images have no id')
    frames = defaultdict(list)
    for img in images:
        vid = img.get('video_id')
        if vid is None:
            report.num_single_images += 1
            continue
        if video_ids is not None and vid not in video_ids:
            report.problems.append(f'image {img["id"]} refers to unknown video {vid}')
        if 'frame_id' not in img:
            report.problems.append(f'image {img["id"]} of video {vid} has no frame_id')
            continue
        frames[vid].append(img['frame_id'])
    for vid, frame_ids in frames.items():
        repeated, missing = frame_id_problems(frame_ids)
        if repeated:
            report.problems.append(f'video {vid} has repeated frame ids {repeated}')
        if missing:
            report.problems.append(f'video {vid} has missing frame ids {missing}')
    report.num_videos = len(set(video_ids or ()) | set(frames))
    report.num_frames = len(images)


def _check_annotations(anns, images_by_id, cats_by_id, report) -> None:
    for dup in _duplicates(ann.get('id') for ann in anns):
        report.problems.append(f'annotation id {dup} is used by several annotations')
    instance_videos = defaultdict(set)
    instances_of_class = defaultdict(set)
    videos_of_class = defaultdict(set)
    for ann in anns:
        aid = ann.get('id')
        image = images_by_id.get(ann.get('image_id'))
        if image is None:
            report.problems.append(
                f'annotation {aid} points at missing image {ann.get("image_id")}')
            continue
        cat = cats_by_id.get(ann.get('category_id'))
        if cat is None:
            report.problems.append(
                f'annotation {aid} has unknown category id {ann.get("category_id")}')
            continue
        why = _box_problem(ann.get('bbox'), image)
        if why:
            report.problems.append(f'annotation {aid} (image {image["id"]}): {why}')
        vid = image.get('video_id')
        if 'video_id' in ann and ann['video_id'] != vid:
            report.problems.append(f'annotation {aid} says video {ann["video_id"]} but its '
                                   f'image {image["id"]} belongs to video {vid}')
        summary = report.classes[cat['name']]
        if ann.get('iscrowd', 0):
            summary.crowd += 1
        else:
            summary.boxes += 1
        videos_of_class[cat['name']].add(vid if vid is not None else ('image', image['id']))
        if ann.get('instance_id') is not None:
            instance_videos[ann['instance_id']].add(vid)
            instances_of_class[cat['name']].add(ann['instance_id'])
    for inst, vids in sorted(instance_videos.items()):
        if len(vids) > 1:
            report.problems.append(
                f'instance id {inst} is reused across videos {sorted(vids, key=str)}')
    for name, summary in report.classes.items():
        summary.instances = len(instances_of_class[name])
        summary.videos = len(videos_of_class[name])


def check_vid_annotations(data: dict) -> VidAnnotationReport:
    """Audit a loaded COCO-VID json (``categories``, ``images``, ``annotations`` and
    optionally ``videos``).

    Problems found: duplicate image/annotation/category ids, images of a video without a
    frame_id, repeated or missing frame ids in a video, images of unknown videos,
    annotations pointing at a missing image or an unknown category, boxes that are not
    [x, y, w, h], empty or outside their image, an annotation whose ``video_id`` differs from
    its image's, and instance ids used in more than one video. Images without ``video_id``
    are still images (DET) and are counted in ``num_single_images``.
    """
    report = VidAnnotationReport()
    if not isinstance(data, dict):
        report.problems.append('the file does not hold a json object')
        return report
    for key in ('categories', 'images', 'annotations'):
        if not isinstance(data.get(key), list):
            report.problems.append(f'top-level "{key}" list is missing')
    if report.problems:
        return report
    cats = data['categories']
    for dup in _duplicates(cat['id'] for cat in cats):
        report.problems.append(f'category id {dup} is used by several categories')
    cats_by_id = {cat['id']: cat for cat in cats}
    report.classes = {cat['name']: ClassSummary() for cat in cats}
    video_ids = None
    if isinstance(data.get('videos'), list):
        video_ids = {video['id'] for video in data['videos']}
        for dup in _duplicates(video['id'] for video in data['videos']):
            report.problems.append(f'video id {dup} is used by several videos')
    _check_images(data['images'], video_ids, report)
    images_by_id = {img.get('id'): img for img in data['images']}
    _check_annotations(data['annotations'], images_by_id, cats_by_id, report)
    return report


def format_report(report: VidAnnotationReport, max_problems: int = 100) -> str:
    """Human-readable summary table, then the first ``max_problems`` problems."""
    lines = [f'videos: {report.num_videos}   frames: {report.num_frames}   '
             f'(still images: {report.num_single_images})',
             f'{"class":<24}{"videos":>8}{"instances":>11}{"boxes":>9}{"crowd":>7}']
    for name, s in report.classes.items():
        lines.append(f'{name:<24}{s.videos:>8}{s.instances:>11}{s.boxes:>9}{s.crowd:>7}')
    if report.problems:
        lines.append(f'{len(report.problems)} problem(s):')
        lines += [f'  {p}' for p in report.problems[:max_problems]]
        if len(report.problems) > max_problems:
            lines.append(f'  ... and {len(report.problems) - max_problems} more')
    else:
        lines.append('no problems found')
    return '\n'.join(lines)
