"""KITTI-MOTS (and driving data in its txt format) -> one COCO-VID json.

    python tools/dataset_converters/kitti_mots_to_coco.py TXT_DIR IMAGE_DIR -o OUT_JSON \
        [--seqs 0002 0006 ...]

Input: one ``<seq>.txt`` per sequence in TXT_DIR, one line per object mask
``time_frame object_id class_id img_height img_width rle`` (``rle``: COCO compressed RLE
string), and the frames ``IMAGE_DIR/<seq>/<frame:06d>.png`` (KITTI's ``image_02``).
Class 1 is car, 2 pedestrian; class 10 with object id 10000 marks an ignore region; the
track is ``object_id`` (``object_id % 1000`` within the class), stable over time.

Output (``file_name`` relative to IMAGE_DIR): ``categories`` car (id 1), pedestrian (id 2);
``videos`` ``id, name`` (= seq); ``images`` for every PNG of a sequence (frames without
objects included, so frame ids stay consecutive) ``id, video_id, frame_id, file_name,
height, width``; ``annotations`` ``id, video_id, image_id, category_id, bbox, area,
iscrowd, segmentation`` (the RLE) and, for objects, ``instance_id`` (unique per
(seq, object_id) in the file). ``bbox`` is ``pycocotools.mask.toBbox`` of the mask (pixel
count convention: a mask spanning columns 3..7 gives x = 3, w = 5); ``area`` the mask's
pixel count.

Ignore regions are kept, not dropped: each becomes one ``iscrowd=1`` annotation per class
(car and pedestrian), without ``instance_id``, so COCO evaluation and mmdet's
``ignore_flag`` discount detections of either class inside it.
"""
import argparse
import json
import os
import os.path as osp
import re
from typing import Dict, List, Optional, Sequence

import cv2
from pycocotools import mask as mask_utils
from tqdm import tqdm

CATEGORIES = [dict(id=1, name='car'), dict(id=2, name='pedestrian')]
IGNORE_CLASS_ID = 10


def parse_mots_line(line: str, where: str) -> dict:
    """One txt line -> ``dict(frame, object_id, class_id, height, width, rle)``;
    ``where`` ('file:line') names the line in errors."""
    fields = line.split()
    if len(fields) != 6:
        raise ValueError(f'{where}: expected "time_frame object_id class_id img_height '
                         f'img_width rle", got {len(fields)} fields')
    try:
        frame, object_id, class_id, height, width = (int(v) for v in fields[:5])
    except ValueError:
        raise ValueError(f'{where}: the first five fields must be integers') from None
    if class_id not in (1, 2, IGNORE_CLASS_ID):
        raise ValueError(f'{where}: unknown class_id {class_id} (1 car, 2 pedestrian, '
                         f'{IGNORE_CLASS_ID} ignore region)')
    return dict(frame=frame, object_id=object_id, class_id=class_id, height=height,
                width=width, rle=dict(size=[height, width], counts=fields[5]))


def _frames_of(image_dir: str, seq: str) -> List[str]:
    seq_dir = osp.join(image_dir, seq)
    if not osp.isdir(seq_dir):
        raise FileNotFoundError(f'{seq_dir}: no image folder for sequence {seq}')
    names = sorted(f for f in os.listdir(seq_dir) if re.fullmatch(r'\d{6}\.png', f))
    expected = [f'{i:06d}.png' for i in range(len(names))]
    if names != expected:
        first = next(e for n, e in zip(names + [''], expected) if n != e)
        raise ValueError(f'{seq_dir}: frame {first} is missing (frames must be numbered '
                         '000000.png, 000001.png, ...)')
    return names


def _mask_annotations(obj: dict, where: str) -> List[dict]:
    """COCO annotations (ids unset) of one mask line."""
    try:
        area = int(mask_utils.area(obj['rle']))
        bbox = [float(v) for v in mask_utils.toBbox(obj['rle'])]
    except Exception as e:  # pycocotools raises bare Exceptions on a corrupt string
        raise ValueError(f'{where}: bad RLE string ({e})') from None
    if area == 0:
        raise ValueError(f'{where}: empty mask')
    segmentation = dict(size=obj['rle']['size'], counts=obj['rle']['counts'])
    if obj['class_id'] == IGNORE_CLASS_ID:
        return [dict(category_id=cat['id'], bbox=bbox, area=area, iscrowd=1,
                     segmentation=segmentation) for cat in CATEGORIES]
    return [dict(category_id=obj['class_id'], bbox=bbox, area=area, iscrowd=0,
                 segmentation=segmentation)]


def convert_kitti_mots(txt_dir: str, image_dir: str,
                       seqs: Optional[Sequence[str]] = None) -> dict:
    """COCO-VID dict of the sequences ``seqs`` (default: every ``*.txt`` in txt_dir)."""
    if seqs is None:
        seqs = sorted(f[:-4] for f in os.listdir(txt_dir) if f.endswith('.txt'))
    out = dict(categories=CATEGORIES, videos=[], images=[], annotations=[])
    instance_ids: Dict[tuple, int] = {}
    for video_id, seq in enumerate(tqdm(seqs, desc='KITTI-MOTS'), 1):
        txt_path = osp.join(txt_dir, f'{seq}.txt')
        frames = _frames_of(image_dir, seq)
        first = cv2.imread(osp.join(image_dir, seq, frames[0]), cv2.IMREAD_UNCHANGED)
        if first is None:
            raise ValueError(f'{osp.join(image_dir, seq, frames[0])}: unreadable image')
        height, width = first.shape[:2]
        out['videos'].append(dict(id=video_id, name=seq))
        image_ids = []
        for frame_id, name in enumerate(frames):
            image_ids.append(len(out['images']) + 1)
            out['images'].append(dict(id=image_ids[-1], video_id=video_id,
                                      frame_id=frame_id, file_name=f'{seq}/{name}',
                                      height=height, width=width))
        with open(txt_path) as f:
            lines = [(i, line) for i, line in enumerate(f, 1) if line.strip()]
        for lineno, line in lines:
            where = f'{txt_path}:{lineno}'
            obj = parse_mots_line(line, where)
            if not 0 <= obj['frame'] < len(frames):
                raise ValueError(f'{where}: frame {obj["frame"]} has no image in '
                                 f'{osp.join(image_dir, seq)} ({len(frames)} frames)')
            if (obj['height'], obj['width']) != (height, width):
                raise ValueError(f'{where}: mask size {obj["height"]}x{obj["width"]} differs '
                                 f'from the images\' {height}x{width}')
            for ann in _mask_annotations(obj, where):
                ann.update(id=len(out['annotations']) + 1, video_id=video_id,
                           image_id=image_ids[obj['frame']])
                if not ann['iscrowd']:
                    track = (seq, obj['object_id'])
                    ann['instance_id'] = instance_ids.setdefault(track, len(instance_ids) + 1)
                out['annotations'].append(ann)
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description='KITTI-MOTS txt to COCO-VID json',
                                     epilog='Format and conventions: see the module docstring.')
    parser.add_argument('txt_dir', help='folder of <seq>.txt files (instances_txt)')
    parser.add_argument('image_dir', help='folder of <seq>/<frame:06d>.png (image_02)')
    parser.add_argument('-o', '--out', required=True, help='output json file')
    parser.add_argument('--seqs', nargs='+', help='sequences to convert, e.g. a train or '
                                                  'val split (default: every txt file)')
    args = parser.parse_args(argv)
    data = convert_kitti_mots(args.txt_dir, args.image_dir, args.seqs)
    os.makedirs(osp.dirname(osp.abspath(args.out)), exist_ok=True)
    with open(args.out, 'w') as f:
        json.dump(data, f)
    print(f'{args.out}: {len(data["videos"])} videos, {len(data["images"])} images, '
          f'{len(data["annotations"])} annotations')


if __name__ == '__main__':
    main()
