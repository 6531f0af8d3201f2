"""ImageNet VID / DET (ILSVRC2015 layout) -> COCO-VID json files in mmtracking's format.

    python tools/dataset_converters/imagenet_vid_to_coco.py ILSVRC_ROOT -o OUT_DIR \
        [--classes CATEGORIES_JSON]

Reads ``Annotations/VID/{train,val}/<video>/<frame:06d>.xml`` and
``Annotations/DET/train/**.xml`` under ILSVRC_ROOT and writes, for the parts that exist,
``imagenet_vid_train.json``, ``imagenet_vid_val.json`` and ``imagenet_det_30cls.json``:

- ``categories``: ``id, name, encode_name`` (``encode_name`` = the XML ``<name>``);
- ``videos``: ``id, name`` (the video folder relative to ``Data/VID/``);
- ``images``: ``id, video_id, frame_id`` (0-based, the file number), ``file_name``
  (relative to ``Data/VID/``, or ``Data/DET/`` for DET), ``height, width``,
  ``is_vid_train_frame``; DET images have neither ``video_id`` nor ``frame_id``;
- ``annotations``: ``id, video_id, image_id, category_id, instance_id, bbox, area,
  iscrowd, occluded, generated``; ``instance_id`` is unique per (video, trackid) within a
  file (each DET object is its own instance; DET has no ``occluded`` / ``generated``).

Pixel convention (as mmtracking): ``bbox = [xmin, ymin, xmax - xmin, ymax - ymin]``,
``area = w * h``, the XML corners taken as continuous coordinates.

Protocol (FGFA / MEGA / mmtracking): ``ImageSets/VID_train_15frames.txt``,
``ImageSets/VID_val_videos.txt`` and ``ImageSets/DET_train_30classes.txt`` are used when
present; the train list's third column is the 0-based frame number of a training frame
(FGFA reads it as the file name; mmtracking's converter subtracts 1). Without them the same
protocol is derived: every annotated video, 15 evenly spaced training frames per train video
(frame ``(2i + 1) * N // 30``, i < 15, which reproduces the FGFA list), and the DET images
holding at least one object of the classes. Objects of other classes are dropped.

``--classes`` takes a json file with the categories to keep, either a list of
``{"name": ..., "id": ..., "encode_name": ...}`` or a dict with such a ``categories`` list
(e.g. a COCO json); ``encode_name`` is the XML ``<name>`` (default: ``name``), ``id`` the
category id (default: position + 1). The default is the 30 VID classes with WordNet ids, so
a synthetic folder whose XML names are its class names (ToyVID) converts with its own list.
"""
import argparse
import json
import os
import os.path as osp
import re
import xml.etree.ElementTree as ET
from typing import Dict, List, Optional, Tuple

from tqdm import tqdm

VID_TRAIN_FRAMES_PER_VIDEO = 15
SPLIT_LISTS = dict(train='VID_train_15frames.txt', val='VID_val_videos.txt')
OUTPUT_NAMES = dict(train='imagenet_vid_train.json', val='imagenet_vid_val.json',
                    det='imagenet_det_30cls.json',
                    train_frames='imagenet_vid_train_15frames.json')


def train_frames_only(data: dict) -> dict:
    """The VID train json cut to its key frames (``is_vid_train_frame``) and their boxes:
    what a single-frame detector trains on with mmdet's CocoDataset, which reads every image
    of a json (step 1 of the two-step recipe, configs/vid_base)."""
    keep = {im['id'] for im in data['images'] if im.get('is_vid_train_frame')}
    return dict(data, images=[im for im in data['images'] if im['id'] in keep],
                annotations=[a for a in data['annotations'] if a['image_id'] in keep])


def default_categories() -> List[dict]:
    from ssga_mmdet.datasets.imagenet_vid_dataset import IMAGENET_VID_CLASSES
    return [dict(id=i, name=name, encode_name=wnid)
            for i, (wnid, name) in enumerate(IMAGENET_VID_CLASSES, 1)]


def load_categories(path: str) -> List[dict]:
    """Categories from a ``--classes`` json file (format in the module docstring)."""
    with open(path) as f:
        data = json.load(f)
    cats = data.get('categories') if isinstance(data, dict) else data
    if not isinstance(cats, list) or not cats:
        raise ValueError(f'{path}: expected a non-empty list of categories or a dict with '
                         'a "categories" list')
    result = []
    for i, cat in enumerate(cats):
        if not isinstance(cat, dict) or not isinstance(cat.get('name'), str):
            raise ValueError(f'{path}: category {i} has no "name": {cat!r}')
        result.append(dict(id=cat.get('id', i + 1), name=cat['name'],
                           encode_name=cat.get('encode_name', cat['name'])))
    for key in ('id', 'name', 'encode_name'):
        values = [c[key] for c in result]
        if len(set(values)) != len(values):
            raise ValueError(f'{path}: repeated category {key} in {values}')
    return result


# ------------------------------------------------------------------------ XML
def _text(node: ET.Element, path: str, xml_path: str) -> str:
    found = node.find(path)
    if found is None or found.text is None or not found.text.strip():
        raise ValueError(f'{xml_path}: missing <{path}>')
    return found.text.strip()


def _number(node: ET.Element, path: str, xml_path: str) -> float:
    text = _text(node, path, xml_path)
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f'{xml_path}: <{path}> is not a number: {text!r}') from None
    return int(value) if value.is_integer() else value


def _flag(node: ET.Element, path: str, xml_path: str) -> bool:
    text = _text(node, path, xml_path)
    if text not in ('0', '1'):
        raise ValueError(f'{xml_path}: <{path}> must be 0 or 1, got {text!r}')
    return text == '1'


def parse_xml(xml_path: str, encode_names, video: bool) -> Tuple[int, int, List[dict]]:
    """``(width, height, objects)`` of one ImageNet XML file.

    Only objects whose ``<name>`` is in ``encode_names`` are returned, as
    ``dict(name, bbox=[xmin, ymin, xmax, ymax])``, plus ``trackid``, ``occluded`` and
    ``generated`` for ``video``. Raises ValueError naming the file and the field for a
    missing, non-numeric or inverted field.
    """
    try:
        root = ET.parse(xml_path).getroot()
    except ET.ParseError as e:
        raise ValueError(f'{xml_path}: not valid XML ({e})') from None
    width = _number(root, 'size/width', xml_path)
    height = _number(root, 'size/height', xml_path)
    if width <= 0 or height <= 0:
        raise ValueError(f'{xml_path}: image size {width}x{height} is not positive')
    objects = []
    for obj in root.findall('object'):
        name = _text(obj, 'name', xml_path)
        if name not in encode_names:
            continue
        x1, x2, y1, y2 = (_number(obj, f'bndbox/{k}', xml_path)
                          for k in ('xmin', 'xmax', 'ymin', 'ymax'))
        if x2 < x1 or y2 < y1:
            raise ValueError(f'{xml_path}: inverted <bndbox> of a {name} object: '
                             f'xmin={x1} xmax={x2} ymin={y1} ymax={y2}')
        item = dict(name=name, bbox=[x1, y1, x2, y2])
        if video:
            item.update(trackid=_text(obj, 'trackid', xml_path),
                        occluded=_flag(obj, 'occluded', xml_path),
                        generated=_flag(obj, 'generated', xml_path))
        objects.append(item)
    return width, height, objects


# ------------------------------------------------------------------ protocol
def even_train_frames(num_frames: int) -> List[int]:
    """FGFA's 15 training frames: the centres of 15 equal segments (0-based)."""
    n = VID_TRAIN_FRAMES_PER_VIDEO
    return sorted({(2 * i + 1) * num_frames // (2 * n) for i in range(n)})


def _read_list(path: str) -> List[List[str]]:
    with open(path) as f:
        return [line.split() for line in f if line.strip()]


def _discover_videos(root: str, split: str) -> Dict[str, int]:
    """{video folder relative to Annotations/VID/: number of frames} from the XML files."""
    split_dir = osp.join(root, 'Annotations', 'VID', split)
    videos = {}
    for dirpath, _, files in sorted(os.walk(split_dir)):
        numbers = sorted(int(f[:-4]) for f in files if re.fullmatch(r'\d+\.xml', f))
        if not numbers:
            continue
        if numbers != list(range(len(numbers))):
            gap = sorted(set(range(numbers[-1] + 1)) - set(numbers))[0]
            raise ValueError(f'{dirpath}: frame {gap:06d}.xml is missing (frames must be '
                             'numbered 000000, 000001, ...)')
        videos[osp.relpath(dirpath, osp.join(root, 'Annotations', 'VID'))] = len(numbers)
    return videos


def vid_split_protocol(root: str, split: str) -> Dict[str, Tuple[int, List[int]]]:
    """{video: (number of frames, training frame numbers)} of ``split``, from the FGFA
    list when ``ImageSets/<list>`` exists, else derived from the XML folders."""
    list_path = osp.join(root, 'ImageSets', SPLIT_LISTS[split])
    protocol = {}
    if osp.exists(list_path):
        for fields in _read_list(list_path):
            if len(fields) != 4:
                raise ValueError(f'{list_path}: expected "video a b num_frames" lines, got '
                                 f'{" ".join(fields)!r}')
            num_frames, frames = protocol.setdefault(fields[0], (int(fields[3]), []))
            if split == 'train':
                frames.append(int(fields[2]))
        return {v: (n, sorted(set(f))) for v, (n, f) in protocol.items()}
    for video, num_frames in _discover_videos(root, split).items():
        protocol[video] = (num_frames,
                           even_train_frames(num_frames) if split == 'train' else [])
    return protocol


# ---------------------------------------------------------------- conversion
class _Ids:
    """Running ids of one output file (all start at 1)."""

    def __init__(self):
        self.counters = dict(video=0, image=0, ann=0, instance=0)

    def next(self, kind: str) -> int:
        self.counters[kind] += 1
        return self.counters[kind]


def _annotation(ids: _Ids, image: dict, obj: dict, cat_id: int, instance_id: int) -> dict:
    x1, y1, x2, y2 = obj['bbox']
    w, h = x2 - x1, y2 - y1
    ann = dict(id=ids.next('ann'), image_id=image['id'], category_id=cat_id,
               instance_id=instance_id, bbox=[x1, y1, w, h], area=w * h, iscrowd=0)
    if 'video_id' in image:
        ann.update(video_id=image['video_id'], occluded=obj['occluded'],
                   generated=obj['generated'])
    return ann


def convert_vid_split(root: str, split: str, categories: List[dict]) -> dict:
    """COCO-VID dict of ``Annotations/VID/<split>`` (``split``: 'train' or 'val')."""
    cat_ids = {c['encode_name']: c['id'] for c in categories}
    out = dict(categories=categories, videos=[], images=[], annotations=[])
    ids = _Ids()
    protocol = vid_split_protocol(root, split)
    for video_name, (num_frames, train_frames) in tqdm(protocol.items(),
                                                       desc=f'VID {split}'):
        video_id = ids.next('video')
        out['videos'].append(dict(id=video_id, name=video_name))
        instance_ids = {}
        train_frames = set(train_frames)
        for frame in range(num_frames):
            stem = f'{video_name}/{frame:06d}'
            xml_path = osp.join(root, 'Annotations', 'VID', f'{stem}.xml')
            if not osp.exists(xml_path):
                raise FileNotFoundError(f'{xml_path}: missing annotation of frame {frame} '
                                        f'of video {video_name} ({num_frames} frames)')
            width, height, objects = parse_xml(xml_path, cat_ids, video=True)
            image = dict(id=ids.next('image'), video_id=video_id, frame_id=frame,
                         file_name=f'{stem}.JPEG', height=height, width=width,
                         is_vid_train_frame=frame in train_frames)
            out['images'].append(image)
            for obj in objects:
                if obj['trackid'] not in instance_ids:
                    instance_ids[obj['trackid']] = ids.next('instance')
                out['annotations'].append(_annotation(
                    ids, image, obj, cat_ids[obj['name']], instance_ids[obj['trackid']]))
    return out


def _det_image_names(root: str) -> Tuple[List[str], bool]:
    """Image names (relative to Annotations/DET/, no extension) and whether they come from
    FGFA's list (otherwise every image with an object of the classes qualifies)."""
    list_path = osp.join(root, 'ImageSets', 'DET_train_30classes.txt')
    if osp.exists(list_path):
        return list(dict.fromkeys(fields[0] for fields in _read_list(list_path))), True
    det_dir = osp.join(root, 'Annotations', 'DET')
    names = []
    for dirpath, _, files in sorted(os.walk(osp.join(det_dir, 'train'))):
        names += [osp.relpath(osp.join(dirpath, f[:-4]), det_dir)
                  for f in sorted(files) if f.endswith('.xml')]
    return names, False


def convert_det(root: str, categories: List[dict]) -> dict:
    """COCO dict of the DET training images of the classes (no videos)."""
    cat_ids = {c['encode_name']: c['id'] for c in categories}
    out = dict(categories=categories, videos=[], images=[], annotations=[])
    ids = _Ids()
    names, listed = _det_image_names(root)
    for name in tqdm(names, desc='DET train'):
        xml_path = osp.join(root, 'Annotations', 'DET', f'{name}.xml')
        if not osp.exists(xml_path):
            raise FileNotFoundError(f'{xml_path}: missing annotation of listed DET image')
        width, height, objects = parse_xml(xml_path, cat_ids, video=False)
        if not listed and not objects:
            continue
        image = dict(id=ids.next('image'), file_name=f'{name}.JPEG', height=height,
                     width=width)
        out['images'].append(image)
        for obj in objects:
            out['annotations'].append(_annotation(
                ids, image, obj, cat_ids[obj['name']], ids.next('instance')))
    return out


def convert_ilsvrc(root: str, out_dir: str,
                   categories: Optional[List[dict]] = None) -> Dict[str, str]:
    """Converts every part of ``root`` that exists; returns {part: written json path}."""
    categories = categories or default_categories()
    jobs = [(split, convert_vid_split, (root, split, categories))
            for split in ('train', 'val')
            if osp.isdir(osp.join(root, 'Annotations', 'VID', split))]
    if osp.isdir(osp.join(root, 'Annotations', 'DET', 'train')):
        jobs.append(('det', convert_det, (root, categories)))
    if not jobs:
        raise FileNotFoundError(f'{root}: neither Annotations/VID/{{train,val}} nor '
                                'Annotations/DET/train exists')
    os.makedirs(out_dir, exist_ok=True)
    written = {}
    outputs = []
    for part, convert, args in jobs:
        data = convert(*args)
        outputs.append((part, data))
        if part == 'train':
            outputs.append(('train_frames', train_frames_only(data)))
    for part, data in outputs:
        written[part] = osp.join(out_dir, OUTPUT_NAMES[part])
        with open(written[part], 'w') as f:
            json.dump(data, f)
        print(f'{written[part]}: {len(data["videos"])} videos, {len(data["images"])} '
              f'images, {len(data["annotations"])} boxes')
    return written


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description='ImageNet VID/DET (ILSVRC2015 layout) to COCO-VID json',
        epilog='Format, protocol and the --classes file: see the module docstring.')
    parser.add_argument('root', help='ILSVRC2015 root (holding Annotations/, Data/, '
                                     'optionally ImageSets/)')
    parser.add_argument('-o', '--out-dir', required=True, help='folder for the json files')
    parser.add_argument('--classes', help='json file of the categories to keep (default: '
                                          'the 30 ImageNet VID classes)')
    args = parser.parse_args(argv)
    categories = load_categories(args.classes) if args.classes else None
    convert_ilsvrc(args.root, args.out_dir, categories)


if __name__ == '__main__':
    main()
