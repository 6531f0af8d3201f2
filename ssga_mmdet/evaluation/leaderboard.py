"""The leaderboard table of ``VIDMetric``: markdown for the log and a ``.md`` file, and a
``.json`` with every number (full precision, fractions of 1, ``null`` where undefined)."""
import json
import math

from mmengine.fileio import put_text

COLUMNS = (  # (header, summary key); headers say the unit, the json keeps fractions
    ('images', 'num_images'), ('GT boxes', 'num_gt_boxes'),
    ('COCO mAP (%)', 'bbox_mAP'), ('COCO AP50 (%)', 'bbox_mAP_50'),
    ('COCO AP75 (%)', 'bbox_mAP_75'), ('VID AP50 (%)', 'vid_AP50'))
SIZE_COLUMNS = (('COCO APs (%)', 'bbox_mAP_s'), ('COCO APm (%)', 'bbox_mAP_m'),
                ('COCO APl (%)', 'bbox_mAP_l'))
CLASS_COLUMNS = (('GT boxes', 'num_gt_boxes'), ('COCO AP (%)', 'bbox_AP'),
                 ('VID AP50 (%)', 'vid_AP50'))
PROTOCOLS = (
    'COCO: pycocotools COCOeval, IoU 0.50:0.05:0.95, at most 100 detections per image, '
    'small/medium/large split at 32^2 and 96^2 px area.',
    'VID AP50: ILSVRC VID devkit; a hit needs IoU >= min(0.5, wh/((w+10)(h+10))) of the GT '
    'box, inclusive-pixel boxes, VOC all-point AP, mean over classes with GT.',
    'slow / medium / fast: GT motion IoU (mean IoU with the same object within +-10 frames) '
    '> 0.9 / 0.7-0.9 / < 0.7 (no neighbour: fast); GT of the other bins ignored '
    '(COCO: COCOeval ignore; VID: FGFA weighting of unmatched detections).',
    'clean / degraded: frames by the json\'s per-image `degraded` flag.')


def leaderboard_markdown(summary: dict) -> str:
    """Markdown tables: one row per subset (all, speed bins, clean/degraded), then per class."""
    lines = [f'### VIDMetric on {summary["ann_file"]}', '',
             f'{summary["num_images"]} of the {summary["num_images_in_ann_file"]} images in '
             'the ann file evaluated (those that received predictions).', '']
    lines += _table(['subset'] + [h for h, _ in COLUMNS],
                    [[name] + [_cell(subset[k], k) for _, k in COLUMNS]
                     for name, subset in summary['subsets'].items()])
    overall = summary['subsets'].get('all')
    if overall is not None:
        lines += ['', 'By object size (all frames):', '']
        lines += _table([h for h, _ in SIZE_COLUMNS],
                        [[_cell(overall[k], k) for _, k in SIZE_COLUMNS]])
        lines += ['', 'Per class (all frames):', '']
        lines += _table(['class'] + [h for h, _ in CLASS_COLUMNS],
                        [[cls] + [_cell(row[k], k) for _, k in CLASS_COLUMNS]
                         for cls, row in overall['per_class'].items()])
    lines += ['', '`-`: undefined (no GT box of that kind). Subsets without GT are left out.']
    lines += [''] + [f'- {p}' for p in PROTOCOLS]
    return '\n'.join(lines)


def write_leaderboard(summary: dict, outfile_prefix: str) -> None:
    """Write ``<prefix>.leaderboard.md`` and ``<prefix>.leaderboard.json``."""
    put_text(leaderboard_markdown(summary) + '\n', f'{outfile_prefix}.leaderboard.md')
    record = _json_safe(dict(summary, protocols=list(PROTOCOLS)))
    put_text(json.dumps(record, indent=2, allow_nan=False) + '\n',
             f'{outfile_prefix}.leaderboard.json')


def _json_safe(value):
    """NaN (undefined AP) -> None, recursively."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def _cell(value, key: str) -> str:
    if key.startswith('num_'):
        return str(value)
    return '-' if math.isnan(value) else f'{100 * value:.1f}'


def _table(header, rows):
    return (['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
            + ['| ' + ' | '.join(row) + ' |' for row in rows])
