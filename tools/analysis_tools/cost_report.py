"""What SSGA costs at full size: the R-50 configs at 600x1000 (random weights are fine for
time) timed and broken down by ``benchmark.py``, written to one page.

    python tools/analysis_tools/cost_report.py [CONFIG ...] [--out docs/cost.md]
        [--work-dir work_dirs/cost] [--study work_dirs/toy_study] [--threads 2]
        [--synthetic 600x1000] [--warmup 5] [--num-frames 4]

For each config: ``benchmark.py CONFIG --synthetic HxW --breakdown --deltas 1.0 -1.0
--out-json WORK_DIR/<config>.json`` (reused when that file exists: delete it to re-time),
4 stages and the first stage alone. The page gives per config the device, the base
detector's time (two-stage: its own test_cfg and the base matched to SSGA's proposal count),
the end-to-end latency ratios, SSGA's own work (the head and ``remember``, from the
profiler, in % of the base profiled the same way: what the end-to-end ratio would show
without the base's own run-to-run spread), each part of the stages, the memory a stored
frame takes and the parameters SSGA adds. The warm-up is longer than the memory (5 frames
for 4 stages), so that the frames timed are those of a long video, whose memory entries
reuse the buffers of the frames it drops.

With ``--study``, the mean stages a trained ToyVID model of the same family runs at delta
0.9 (the study's ``benchmark.json`` for two-stage configs, ``benchmark_dino.json`` for the
DETR family) and SSGA's own work at that stage count, interpolated linearly between the
measured 1 and 4 stages (each stage reads one past frame: a stage costs about the same
whichever it is; the page says it is an interpolation).
"""
import argparse
import json
import os
import os.path as osp
import subprocess
import sys
from typing import List, Optional

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))
CONFIGS = ['configs/ssga/ssga_faster-rcnn_r50_fpn_8xb1-7e_imagenetvid.py',
           'configs/ssga/ssga_deformable-detr_r50_8xb1-7e_imagenetvid.py']
# the study's benchmark of the trained toy model of each family: its stage count at delta 0.9
STUDY_BENCHMARKS = {'two-stage': 'benchmark.json', 'DETR': 'benchmark_dino.json'}


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('configs', nargs='*', default=CONFIGS, help='SSGA configs')
    parser.add_argument('--out', default='docs/cost.md', help='the page to write')
    parser.add_argument('--work-dir', default='work_dirs/cost', help='benchmark jsons')
    parser.add_argument('--study', help='a ToyVID study dir (tools/toy_vid_study.py)')
    parser.add_argument('--threads', type=int, default=2)
    parser.add_argument('--synthetic', default='600x1000', metavar='HxW')
    parser.add_argument('--warmup', type=int, default=5)
    parser.add_argument('--num-frames', type=int, default=4)
    return parser.parse_args(argv)


def benchmark(config: str, out_json: str, args) -> dict:
    if not osp.exists(out_json):
        os.makedirs(osp.dirname(out_json) or '.', exist_ok=True)
        cmd = [sys.executable, osp.join(ROOT, 'tools/analysis_tools/benchmark.py'), config,
               '--synthetic', args.synthetic, '--threads', str(args.threads),
               '--warmup', str(args.warmup), '--num-frames', str(args.num_frames),
               '--deltas', '1.0', '-1.0', '--breakdown', '--out-json', out_json + '.part']
        print(' '.join(cmd), flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT)
        os.replace(out_json + '.part', out_json)
    with open(out_json) as f:
        return json.load(f)


def family(result: dict) -> str:
    """The base's family, from the adapter the benchmarked model ran on."""
    return 'two-stage' if result['adapter'] == 'TwoStageAdapter' else 'DETR'


def toy_stages(study: Optional[str], kind: str) -> Optional[float]:
    """Mean stages the study's trained toy model of ``kind`` runs at delta 0.9, or None."""
    path = osp.join(study, STUDY_BENCHMARKS[kind]) if study else None
    if path is None or not osp.exists(path):
        return None
    with open(path) as f:
        rows = json.load(f)['rows']
    return next((r['stages'] for r in rows if r['delta'] == 0.9), None)


def own_at(stages: float, one: dict, four: dict) -> float:
    """SSGA's own work (ms) at a mean stage count, between the measured 1 and 4 stages."""
    return one['own'] + (stages - 1) / 3 * (four['own'] - one['own'])


def section(config: str, result: dict, study: Optional[str]) -> List[str]:
    run = result['runs'][-1]
    device = run['device']
    rows = {r['delta']: r for r in run['rows']}
    parts = {b['delta']: b for b in run['breakdown']}
    four, one = parts[1.0], parts[-1.0]
    kind = family(result)
    h, w = result['input_shape']
    matched = run.get('matched_base_s')
    lines = [f'## {osp.basename(config)}', '',
             f'{kind} base, input {h}x{w}, random weights, batch 1, {result["num_frames"]} '
             f'timed frames after {result["warmup"]} warm-up frames, on {device}.', '']
    lines += ['| | ms/frame | latency / base | latency / matched base |', '|---|---|---|---|',
              f'| base detector, its test_cfg | {run["base_s"] * 1e3:.1f} | 1.000 | '
              + (f'{run["base_s"] / matched:.3f} |' if matched else '- |')]
    if matched:
        lines.append(f'| base at {run["matched_proposals"]} proposals (matched) | '
                     f'{matched * 1e3:.1f} | {matched / run["base_s"]:.3f} | 1.000 |')
    for delta, label in ((1.0, '4 stages'), (-1.0, 'first stage alone')):
        r = rows[delta]
        lines.append(f'| +SSGA, {label} | {r["seconds"] * 1e3:.1f} | {r["latency_ratio"]:.3f} | '
                     + (f'{r["matched_latency_ratio"]:.3f} |' if matched else '- |'))
    lines += ['', 'SSGA\'s own work, torch.profiler, ms per frame and % of the '
              f'{"matched " if matched else ""}base profiled the same way '
              f'({four["base"]:.1f} ms/frame):', '',
              '| part | 4 stages | % | first stage | % |', '|---|---|---|---|---|']

    def cells(ms_four, ms_one):
        return (f'{ms_four:.2f} | {100 * ms_four / four["base"]:.2f}% | {ms_one:.2f} | '
                f'{100 * ms_one / one["base"]:.2f}% |')
    for label in four['parts']:
        lines.append(f'| {label} | ' + cells(four['parts'][label], one['parts'][label]))
    lines += ['| head (stages + stop) | ' + cells(four['head'], one['head']),
              '| remember (memory entry) | ' + cells(four['remember'], one['remember']),
              '| **own work: head + remember** | ' + cells(four['own'], one['own'])]
    stages = toy_stages(study, kind)
    if stages is not None:
        own = own_at(stages, one, four)
        lines += ['', f'At delta 0.9 the trained ToyVID {kind} model of the study runs '
                  f'{stages:.2f} stages a frame; interpolated between the 1 and 4 stages '
                  f'above, SSGA\'s own work there is {own:.1f} ms, '
                  f'{100 * own / four["base"]:.2f}% of the base.']
    memory, params = result.get('memory'), result.get('params')
    lines.append('')
    if memory:
        lines.append(f'Memory: {memory["bytes"] / 2**20:.2f} MB per stored frame '
                     f'({memory["dtype"]}), {memory["frames"]} frames kept.')
    if params:
        lines.append(f'Parameters: the base {params["base"] / 1e6:.2f} M, SSGA adds '
                     f'{params["added"] / 1e6:.2f} M ({100 * params["added"] / params["base"]:.1f}%'
                     f' of the base).')
    return lines + ['']


def write_page(path: str, sections: List[List[str]], command: str) -> None:
    lines = ['# What SSGA costs at full size', '',
             f'Written by `{command}` (`tools/analysis_tools/cost_report.py`); every figure '
             'is measured on the device named beside it. SSGA\'s own work is the head and '
             'the memory entry timed by the profiler, against the base profiled in the '
             'same run: the end-to-end ratios also carry the base\'s own run-to-run '
             'spread, several % at these sizes on a shared CPU.', '']
    for s in sections:
        lines += s
    with open(path, 'w') as f:
        f.write('\n'.join(lines).rstrip() + '\n')


def main(argv=None):
    args = parse_args(argv)
    sections = []
    for config in args.configs:
        name = osp.splitext(osp.basename(config))[0]
        result = benchmark(config, osp.join(args.work_dir, f'{name}.json'), args)
        sections.append(section(config, result, args.study))
    command = 'python tools/analysis_tools/cost_report.py' + (
        f' --study {args.study}' if args.study else '')
    write_page(args.out, sections, command)
    print(f'written {args.out}')


if __name__ == '__main__':
    main()
