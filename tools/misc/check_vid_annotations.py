"""Audit a COCO-VID annotation file and print a per-class summary.

    python tools/misc/check_vid_annotations.py ANN_JSON

Checks (see ``ssga_mmdet.datasets.vid_annotation_check``): duplicate image / annotation /
category / video ids, missing or repeated frame ids, boxes that are empty or outside their
image, unknown category ids, instance ids reused across videos, annotations pointing at a
missing image or disagreeing with their image's video. Exit code 1 when any problem is found.
"""
import argparse
import json
import sys

from ssga_mmdet.datasets.vid_annotation_check import check_vid_annotations, format_report


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description='Validate a COCO-VID json file')
    parser.add_argument('ann_file', help='COCO-VID json (mmtracking format)')
    args = parser.parse_args(argv)
    try:
        with open(args.ann_file) as f:
            data = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        print(f'{args.ann_file}: cannot read json ({e})')
        return 1
    report = check_vid_annotations(data)
    print(f'{args.ann_file}')
    print(format_report(report))
    return 1 if report.problems else 0


if __name__ == '__main__':
    sys.exit(main())
