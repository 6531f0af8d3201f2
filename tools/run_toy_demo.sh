#!/usr/bin/env bash
# The README's main job on the embedded default, ToyVID, following the two-step recipe:
#   1. train the single-frame base detector with plain mmdet,
#   2. finetune SSGA on it with the base frozen,
# then score both on the same validation videos and print the leaderboard rows: the base,
# +SSGA with every stage (delta 1.0) and +SSGA with the dynamic stop at the default delta 0.9.
# Each step is skipped when its output exists (delete work_dirs/toy_demo to start over).
set -euo pipefail
cd "$(dirname "$0")/.."
py=${PYTHON_BIN:-.venv/bin/python}
data=${TOY_DATA:-data/toy_vid}
out=${WORK_DIR:-work_dirs/toy_demo}
base_cfg=configs/toy/faster-rcnn_r18-tiny_fpn_1xb8-4e_toyvid.py
ssga_cfg=configs/ssga/ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py
data_opts=(train_dataloader.dataset.data_root="$data/" val_dataloader.dataset.data_root="$data/"
           test_dataloader.dataset.data_root="$data/"
           val_evaluator.ann_file="$data/annotations/toy_vid_val.json"
           test_evaluator.ann_file="$data/annotations/toy_vid_val.json")
no_val=(val_cfg=None val_dataloader=None val_evaluator=None)  # each model is scored once, below
last_ckpt() { if [ -f "$1/last_checkpoint" ]; then cat "$1/last_checkpoint"; fi; }  # mmengine's

if [ ! -f "$data/annotations/toy_vid_val.json" ]; then
    echo "== generating ToyVID in $data"
    "$py" tools/dataset_converters/make_toy_vid.py "$data"
fi

if [ -z "$(last_ckpt "$out/base")" ]; then
    echo "== step 1: training the single-frame base detector ($base_cfg)"
    # mmdet's RoI extractor computed by the plugin's gather: the same features and gradients,
    # training about 1.6x faster on the CPU (scored below as the config says, with mmcv's op)
    "$py" tools/train.py "$base_cfg" --work-dir "$out/base" --cfg-options "${data_opts[@]}" \
        "${no_val[@]}" model.roi_head.bbox_roi_extractor.type=GatherRoIExtractor
fi
base_ckpt=$(last_ckpt "$out/base")

if [ -z "$(last_ckpt "$out/ssga")" ]; then
    echo "== step 2: finetuning SSGA on $base_ckpt ($ssga_cfg)"
    "$py" tools/train.py "$ssga_cfg" --work-dir "$out/ssga" --cfg-options "${data_opts[@]}" \
        load_from="$base_ckpt" "${no_val[@]}"
fi
ssga_ckpt=$(last_ckpt "$out/ssga")

echo "== scoring the base detector and +SSGA on the ToyVID val videos"
"$py" tools/test.py "$base_cfg" "$base_ckpt" --work-dir "$out/base" \
    --cfg-options "${data_opts[@]}" test_evaluator.outfile_prefix="$out/base/test"
for delta in 1.0 0.9; do
    "$py" tools/test.py "$ssga_cfg" "$ssga_ckpt" --work-dir "$out/ssga_delta$delta" \
        --cfg-options "${data_opts[@]}" model.ssga_head.test_cfg.delta=$delta \
        test_evaluator.outfile_prefix="$out/ssga_delta$delta/test"
done

echo "== leaderboard (ToyVID val, percent; stages used per frame in each stages_used_test.json)"
"$py" tools/misc/compare_leaderboards.py base="$out/base/test.leaderboard.json" \
    "+SSGA delta 0.9=$out/ssga_delta0.9/test.leaderboard.json" \
    "+SSGA all stages=$out/ssga_delta1.0/test.leaderboard.json" --out "$out/leaderboard.md"
