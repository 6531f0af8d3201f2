"""A COCO-pretrained mmdet checkpoint -> the same detector with the 30 ImageNet VID classes.

    python tools/model_converters/coco_to_vid_classes.py IN.pth OUT.pth \
        [--mapping MAPPING.json] [--init mean|prior]

Then train step 1 of the two-step recipe (docs/two_step_recipe.md) from OUT.pth with
``--cfg-options load_from=OUT.pth``; every tensor then loads, none is reported as trained
from scratch.

Only the class-indexed rows change; every other tensor is copied as is. Class-indexed
tensors are found by name and shape (80 COCO classes):

=====================================  ===========  =====================================
tensor (key ends with)                 COCO rows    head type
=====================================  ===========  =====================================
``fc_cls.{weight,bias}``               80           sigmoid classifier (Conditional/DAB-DETR)
``fc_cls.{weight,bias}``               81           softmax + background last (R-CNN, DETR)
``cls_branches.<i>.{weight,bias}``     80           sigmoid (Deformable DETR, DINO)
``fc_reg.{weight,bias}``               320          class-specific box deltas, 4 a class
                                                    (R-CNN; 4 rows = class-agnostic: kept)
``label_embedding.weight``             80           DINO's denoising label embedding
``conv_logits.{weight,bias}``          80           Mask R-CNN's per-class mask logits
=====================================  ===========  =====================================

A VID class with a COCO counterpart (``VID_FROM_COCO``) gets a copy of that class's rows;
the others are initialised by ``--init``:

- ``mean`` (default): the mean of the 80 COCO class rows (for box deltas, of the 80 four-row
  blocks), i.e. the new class starts as "an average COCO object";
- ``prior``: classifier rows as a fresh mmdet head starts them — weight 0 and, for sigmoid
  heads, bias at the focal-loss prior log(0.01 / 0.99) (``bias_init_with_prob(0.01)``), for
  softmax heads bias 0; box-delta, label-embedding and mask rows still take the mean.

The background row of a softmax head is kept, as the last row. ``--mapping`` takes a json
object ``{"vid_class": "coco_class" or null}`` that overrides the defaults (e.g.
``{"giant_panda": "bear"}``). The checkpoint's ``meta.dataset_meta.classes`` (or mmdet 2's
``meta.CLASSES``), when present, must be 80 classes with the copied ones at their COCO
positions; the output's are the VID classes.
"""
import argparse
import json
import math
import os.path as osp
import re
import sys
from typing import Dict, List, Optional, Sequence, Tuple

import torch

from mmdet.datasets import CocoDataset
from mmengine.runner.checkpoint import _load_checkpoint

import ssga_mmdet.compat  # noqa: F401  (mmengine checkpoints load under torch >= 2.6)
from ssga_mmdet.datasets import IMAGENET_VID_CLASSES

COCO_CLASSES = tuple(CocoDataset.METAINFO['classes'])
VID_CLASSES = tuple(name for _, name in IMAGENET_VID_CLASSES)
# ImageNet VID class -> its COCO class (the same category; the other 14 VID classes —
# antelope, fox, giant_panda, hamster, lion, lizard, monkey, rabbit, red_panda, snake,
# squirrel, tiger, turtle, whale — have none).
VID_FROM_COCO = {
    'airplane': 'airplane', 'bear': 'bear', 'bicycle': 'bicycle', 'bird': 'bird',
    'bus': 'bus', 'car': 'car', 'cattle': 'cow', 'dog': 'dog', 'domestic_cat': 'cat',
    'elephant': 'elephant', 'horse': 'horse', 'motorcycle': 'motorcycle', 'sheep': 'sheep',
    'train': 'train', 'watercraft': 'boat', 'zebra': 'zebra',
}
INITS = ('mean', 'prior')
PRIOR_PROB = 0.01

# (pattern on the key, kind); kinds: 'scores' (1 row a class, maybe + background),
# 'boxes' (4 rows a class), 'rows' (1 row a class, no background, no score prior)
CLASS_TENSORS = [
    (re.compile(r'(^|\.)fc_cls\.(weight|bias)$'), 'scores'),
    (re.compile(r'(^|\.)cls_branches\.\d+\.(weight|bias)$'), 'scores'),
    (re.compile(r'(^|\.)fc_reg\.(weight|bias)$'), 'boxes'),
    (re.compile(r'(^|\.)label_embedding\.weight$'), 'rows'),
    (re.compile(r'(^|\.)conv_logits\.(weight|bias)$'), 'rows'),
]


def class_map(src: Sequence[str] = COCO_CLASSES, dst: Sequence[str] = VID_CLASSES,
              mapping: Optional[Dict[str, Optional[str]]] = None) -> List[Optional[int]]:
    """For each ``dst`` class, the index of its ``src`` class, or None."""
    table = dict(VID_FROM_COCO)
    for name, source in (mapping or {}).items():
        if name not in dst:
            raise KeyError(f'--mapping: {name!r} is not one of the target classes {dst}')
        if source is not None and source not in src:
            raise KeyError(f'--mapping: {source!r} (for {name!r}) is not a COCO class')
        table[name] = source
    return [None if table.get(name) is None else src.index(table[name]) for name in dst]


def find_class_tensors(state_dict: Dict[str, torch.Tensor],
                       num_src: int = len(COCO_CLASSES)) -> Tuple[Dict[str, tuple], List[str]]:
    """``{key: (kind, rows per class, has background)}`` of the class-indexed tensors, and
    the keys left alone (class-agnostic box regressors)."""
    found, agnostic = {}, []
    for key, value in state_dict.items():
        kind = next((k for pattern, k in CLASS_TENSORS if pattern.search(key)), None)
        if kind is None or value.dim() == 0:
            continue
        rows = value.shape[0]
        if kind == 'boxes':
            if rows == 4:
                agnostic.append(key)
                continue
            if rows != 4 * num_src:
                raise ValueError(f'{key}: {rows} rows, expected 4 (class-agnostic) or '
                                 f'{4 * num_src} (4 box deltas for each of {num_src} classes)')
            found[key] = ('boxes', 4, False)
        elif kind == 'scores' and rows in (num_src, num_src + 1):
            found[key] = ('scores', 1, rows == num_src + 1)
        elif kind == 'rows' and rows == num_src:
            found[key] = ('rows', 1, False)
        else:
            raise ValueError(f'{key}: {rows} rows, expected {num_src}'
                             + (f' or {num_src + 1} (with background)' if kind == 'scores'
                                else '') + f': not a {num_src}-class checkpoint')
    return found, agnostic


def convert_rows(value: torch.Tensor, index: Sequence[Optional[int]], kind: str,
                 rows_per_class: int, background: bool, init: str, is_bias: bool,
                 num_src: int = len(COCO_CLASSES)) -> torch.Tensor:
    """The rows of ``value`` for the target classes: copies where ``index`` has a source
    class, ``init`` elsewhere; the background row, if any, kept last."""
    blocks = value[:num_src * rows_per_class].reshape(num_src, rows_per_class,
                                                      *value.shape[1:])
    if init == 'prior' and kind == 'scores':
        fill = torch.zeros_like(blocks[0])
        if is_bias and not background:
            fill += -math.log((1 - PRIOR_PROB) / PRIOR_PROB)
    else:
        fill = blocks.double().mean(0).to(value.dtype)
    rows = [blocks[j] if j is not None else fill for j in index]
    out = torch.stack(rows).reshape(len(index) * rows_per_class, *value.shape[1:])
    if background:
        out = torch.cat([out, value[num_src * rows_per_class:]])
    return out.clone()


def convert_state_dict(state_dict: Dict[str, torch.Tensor],
                       mapping: Optional[Dict[str, Optional[str]]] = None,
                       init: str = 'mean') -> Tuple[Dict[str, torch.Tensor], dict]:
    """The state dict with the 30 VID classes, and a report: ``tensors`` {key: (old shape,
    new shape, kind, background)}, ``copied`` {vid class: coco class}, ``scratch`` [vid
    classes], ``agnostic`` [keys]."""
    if init not in INITS:
        raise ValueError(f'init must be one of {INITS}, got {init!r}')
    index = class_map(mapping=mapping)
    found, agnostic = find_class_tensors(state_dict)
    if not found:
        raise ValueError('no classification layer with 80 (or 81) COCO rows in this '
                         'checkpoint (looked for ' + ', '.join(p.pattern for p, _ in
                                                              CLASS_TENSORS) + ')')
    new, tensors = dict(state_dict), {}
    for key, (kind, per_class, background) in found.items():
        value = state_dict[key]
        new[key] = convert_rows(value, index, kind, per_class, background, init,
                                key.endswith('.bias'))
        tensors[key] = (tuple(value.shape), tuple(new[key].shape), kind, background)
    report = dict(tensors=tensors, agnostic=agnostic, init=init,
                  copied={VID_CLASSES[i]: COCO_CLASSES[j] for i, j in enumerate(index)
                          if j is not None},
                  scratch=[VID_CLASSES[i] for i, j in enumerate(index) if j is None])
    return new, report


def checkpoint_classes(checkpoint: dict) -> Optional[Tuple[str, ...]]:
    meta = checkpoint.get('meta') or {}
    classes = (meta.get('dataset_meta') or {}).get('classes') or meta.get('CLASSES')
    return None if classes is None else tuple(classes)


def format_report(report: dict) -> str:
    kinds = dict(scores='class scores', boxes='class-specific box deltas (4 rows a class)',
                 rows='one row a class')
    init = ('the mean of the 80 COCO class rows' if report['init'] == 'mean' else
            'the head\'s fresh-init prior (weight 0, sigmoid bias log(0.01/0.99), softmax '
            'bias 0; box/embedding rows: the mean of the COCO rows)')
    lines = [f'COCO ({len(COCO_CLASSES)} classes) -> ImageNet VID ({len(VID_CLASSES)} '
             f'classes); converted tensors:']
    for key, (old, new, kind, background) in report['tensors'].items():
        lines.append(f'  {key}: {old} -> {new}, {kinds[kind]}'
                     + (', background row kept last' if background else ''))
    for key in report['agnostic']:
        lines.append(f'  {key}: class-agnostic, unchanged')
    lines.append(f'copied from COCO ({len(report["copied"])} classes):')
    for vid, coco in report['copied'].items():
        lines.append(f'  {VID_CLASSES.index(vid):2d} {vid:<13} <- '
                     f'{COCO_CLASSES.index(coco):2d} {coco}')
    lines.append(f'trained from scratch ({len(report["scratch"])} classes, initialised with '
                 f'{init}): ' + ', '.join(report['scratch']))
    return '\n'.join(lines)


def convert_checkpoint(src: str, dst: str, mapping: Optional[dict] = None,
                       init: str = 'mean') -> dict:
    """Reads ``src``, writes ``dst`` (``state_dict`` + ``meta``), prints and returns the
    report."""
    checkpoint = _load_checkpoint(src, map_location='cpu')
    classes = checkpoint_classes(checkpoint)
    if classes is not None:  # the rows to copy must be those COCO classes
        used = [COCO_CLASSES[j] for j in class_map(mapping=mapping) if j is not None]
        if len(classes) != len(COCO_CLASSES) or any(
                classes[COCO_CLASSES.index(name)] != name for name in used):
            raise ValueError(f'{src}: its classes are not the 80 COCO classes (e.g. '
                             f'{list(classes[:4])}, {len(classes)} in all): already '
                             f'converted?')
    new, report = convert_state_dict(checkpoint.get('state_dict', checkpoint), mapping, init)
    meta = dict(dataset_meta=dict(classes=VID_CLASSES), converted_from=osp.basename(src),
                class_mapping={vid: report['copied'].get(vid) for vid in VID_CLASSES},
                new_class_init=init)
    torch.save(dict(meta=meta, state_dict=new), dst)
    print(format_report(report))
    print(f'wrote {dst}')
    return report


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        description='COCO-pretrained mmdet checkpoint -> the 30 ImageNet VID classes',
        epilog='Which tensors change and how new classes start: see the module docstring.')
    parser.add_argument('src', metavar='IN.pth', help='COCO-pretrained mmdet checkpoint')
    parser.add_argument('dst', metavar='OUT.pth', help='where the converted checkpoint goes')
    parser.add_argument('--mapping', help='json file {"vid_class": "coco_class" or null} '
                        'overriding the default correspondences')
    parser.add_argument('--init', choices=INITS, default='mean',
                        help='rows of the VID classes without a COCO counterpart: the mean '
                        'of the COCO rows (default) or the fresh-head prior')
    return parser.parse_args(argv)


def main(argv=None) -> None:
    args = parse_args(argv)
    mapping = None
    if args.mapping:
        with open(args.mapping) as f:
            mapping = json.load(f)
        if not isinstance(mapping, dict):
            sys.exit(f'{args.mapping}: expected a json object {{"vid_class": "coco_class"}}')
    try:
        convert_checkpoint(args.src, args.dst, mapping, args.init)
    except (KeyError, ValueError) as error:
        sys.exit(f'error: {error.args[0] if error.args else error}')


if __name__ == '__main__':
    main()
