"""Print leaderboard rows of several runs side by side (e.g. a base detector and +SSGA).

    python tools/misc/compare_leaderboards.py base=work_dirs/a/vid.leaderboard.json \
        +SSGA=work_dirs/b/vid.leaderboard.json [--out table.md]

Each argument is NAME=PATH to a ``.leaderboard.json`` written by ``VIDMetric``. Rows are
the runs; columns the COCO mAP / AP50 / AP75 and VID AP50 on all, clean and degraded frames
and on slow / medium / fast objects (percent). The last row is the difference between the
last run and the first.
"""
import argparse
import json
import math

COLUMNS = [('all', 'bbox_mAP', 'mAP'), ('all', 'bbox_mAP_50', 'AP50'),
           ('all', 'bbox_mAP_75', 'AP75'), ('all', 'vid_AP50', 'VID AP50'),
           ('clean', 'bbox_mAP_50', 'AP50 clean'), ('degraded', 'bbox_mAP_50', 'AP50 degraded'),
           ('degraded', 'bbox_mAP', 'mAP degraded'), ('slow', 'bbox_mAP', 'mAP slow'),
           ('medium', 'bbox_mAP', 'mAP medium'), ('fast', 'bbox_mAP', 'mAP fast')]


def read_row(path: str) -> list:
    with open(path) as f:
        subsets = json.load(f)['subsets']
    row = []
    for subset, key, _ in COLUMNS:
        value = subsets.get(subset, {}).get(key)
        row.append(math.nan if value is None else 100 * value)
    return row


def comparison_table(runs: list) -> str:
    """runs: [(name, path)] -> a markdown table with a difference row (last - first)."""
    rows = [(name, read_row(path)) for name, path in runs]
    lines = ['| run | ' + ' | '.join(h for *_, h in COLUMNS) + ' |',
             '|' + '---|' * (len(COLUMNS) + 1)]
    lines += [f'| {name} | ' + ' | '.join(_cell(v) for v in row) + ' |' for name, row in rows]
    if len(rows) > 1:
        diff = [b - a for a, b in zip(rows[0][1], rows[-1][1])]
        lines.append(f'| {rows[-1][0]} - {rows[0][0]} | ' +
                     ' | '.join(_cell(v, signed=True) for v in diff) + ' |')
    return '\n'.join(lines)


def _cell(value: float, signed: bool = False) -> str:
    if math.isnan(value):
        return '-'
    return f'{value:+.1f}' if signed else f'{value:.1f}'


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('runs', nargs='+', help='NAME=PATH to a .leaderboard.json')
    parser.add_argument('--out', help='also write the table to this markdown file')
    args = parser.parse_args()
    runs = []
    for run in args.runs:
        name, sep, path = run.partition('=')
        if not sep:
            parser.error(f'{run!r}: expected NAME=PATH')
        runs.append((name, path))
    table = comparison_table(runs)
    print(table)
    if args.out:
        with open(args.out, 'w') as f:
            f.write(table + '\n')


if __name__ == '__main__':
    main()
