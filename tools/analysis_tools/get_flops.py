"""FLOPs and parameters of an SSGA model's base detector and of its SSGA head.

    python tools/analysis_tools/get_flops.py CONFIG [--shape 600 1000] [--cfg-options k=v]

Counted with mmengine's ``FlopAnalyzer`` / ``parameter_count`` (what
``get_model_complexity_info`` runs; an fvcore port that traces the model with ``torch.jit``)
on one input of the given size (H W, after resizing; padded as the model's data preprocessor
pads), random weights (FLOPs do not depend on them):

- base detector: backbone, neck, and the rest (transformer / RPN + RoI head) in ``tensor``
  mode, as mmdet's own get_flops counts it: raw head outputs, no post-processing (NMS, top-k).
- the base detector as SSGA runs it: ``extract_feat`` + the adapter's ``frame_objects``
  (features, embeddings, boxes, scores of the objects handed to the head).
- SSGA head: per stage (stage i's cost = head with i stages minus head with i - 1) and all
  stages, on the objects the base detector hands it (DETR: every query), RoI extraction,
  cross-attention, MLPs and box refinement included.

Convention and blind spots, printed with the numbers: one fused multiply-add counts as one
FLOP (fvcore's convention, i.e. MACs). Elementwise ops, activations, softmax, pooling and
post-processing count zero by that convention. Formulas added here: mmcv's RoIAlign (a custom
op; 4 multiply-adds per bilinear sample, sampling_ratio^2 samples per output value), the
same sampling as the head's weighted gather (``embedding_bag``: one per index and channel) and
``scaled_dot_product_attention`` (Q K^T and A V, what ``nn.MultiheadAttention`` runs) and ``baddbmm`` (as mmengine counts
bmm);
mmengine counts ``grid_sample`` (the CPU path of MultiScaleDeformableAttention) as 4 per output
value. Any other op with compute but no formula counts zero and is listed in the output; the
model is traced on CPU, so MultiScaleDeformableAttention takes its PyTorch path.
"""
import argparse
import copy
import dataclasses
import re
from typing import Dict, List

import numpy as np
import torch
from mmengine.analysis import FlopAnalyzer, parameter_count
from mmengine.analysis.jit_handles import get_shape
from mmengine.config import DictAction
from torch import nn

from benchmark import synthetic_frame  # noqa: E402 (the sibling tool)
from ssga_mmdet.apis import OnlineVideoDetector

GIGA, MEGA = 1e9, 1e6


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description='FLOPs of the base detector and SSGA head')
    parser.add_argument('config', help='SSGA config file')
    parser.add_argument('--shape', type=int, nargs='+', default=[600, 1000],
                        help='input size: H W, or one number for a square')
    parser.add_argument('--cfg-options', nargs='+', action=DictAction,
                        help='override config settings, key=value')
    args = parser.parse_args(argv)
    if len(args.shape) == 1:
        args.shape = args.shape * 2
    if len(args.shape) != 2 or min(args.shape) < 1:
        parser.error(f'--shape takes H W, got {args.shape}')
    return args


class _Call(nn.Module):
    """A module whose forward is ``fn(*inputs)``, for tracing; ``owner`` (the whole SSGA
    model: the head reads the base classifier) is registered so that its parameters are
    traced as parameters and FLOPs are attributed to its submodules by name."""

    def __init__(self, owner: nn.Module, fn):
        super().__init__()
        self.owner = owner
        self.fn = fn

    def forward(self, *inputs):
        return self.fn(*inputs)


def roi_align_flops(inputs, outputs) -> int:
    """mmcv RoIAlign: each output value averages sampling_ratio^2 bilinear samples of 4
    multiply-adds (sampling_ratio <= 0, adaptive, is taken as 2)."""
    shape = get_shape(outputs[0])
    ratio = 2
    try:  # apply(input, rois, output_size, spatial_scale, sampling_ratio, pool_mode, aligned)
        scalar = outputs[0].node().scalar_args()[2]
        if isinstance(scalar, int) and not isinstance(scalar, bool) and scalar > 0:
            ratio = scalar
    except (AttributeError, IndexError, RuntimeError):
        pass
    return int(np.prod(shape)) * 4 * ratio * ratio if shape else 0


def embedding_bag_flops(inputs, outputs) -> int:
    """F.embedding_bag with per-sample weights (the head's RoIAlign as a weighted gather):
    one multiply-add per gathered value, i.e. per index and channel."""
    weight, indices = get_shape(inputs[0]), get_shape(inputs[1])
    return int(np.prod(indices)) * weight[-1] if weight and indices else 0


def baddbmm_flops(inputs, outputs) -> int:
    """baddbmm(bias, x (b, n, k), w (b, k, m)) (the head's S x S grouped conv as a batched
    matmul): b * n * k * m, as mmengine counts bmm."""
    x, w = get_shape(inputs[1]), get_shape(inputs[2])
    return x[0] * x[1] * x[2] * w[2] if x and w else 0


def sdpa_flops(inputs, outputs) -> int:
    """scaled_dot_product_attention (what nn.MultiheadAttention calls): Q K^T and A V."""
    q, k, v = (get_shape(x) for x in inputs[:3])
    if not (q and k and v):
        return 0
    batch = int(np.prod(q[:-2]))
    return batch * q[-2] * k[-2] * (q[-1] + v[-1])


# Ops without FLOPs in fvcore's convention (elementwise, shapes, indexing, pooling):
# listed apart from the ops that carry real compute but have no formula.
CONVENTION_ZERO = re.compile(
    r'aten::(add|add_|sub|rsub|mul|mul_|div|div_|neg|exp|log|log2|sqrt|rsqrt|pow|sin|cos|'
    r'sigmoid|sigmoid_|relu|relu_|softmax|log_softmax|sum|mean|max|min|abs|where|repeat|'
    r'repeat_interleave|meshgrid|linspace|new_ones|new_zeros|_shape_as_tensor|unflatten|'
    r'max_pool2d|topk|sort|gather|masked_fill|floor|ceil|round|lt|gt|ge|le|ne|all|any|'
    r'reciprocal|tanh|erf|gelu|silu|cumsum|one_hot|argmax|scatter|full_like|ones_like|'
    r'zeros_like|type_as|stack|roll|flip|index_put_|remainder|floor_divide|atan2|minimum|'
    r'maximum|numel|as_strided)$|profiler::')


def analyse(owner: nn.Module, fn, inputs: tuple) -> FlopAnalyzer:
    flops = FlopAnalyzer(_Call(owner, fn), inputs)
    flops.set_op_handle('prim::PythonOp.RoIAlignFunction', roi_align_flops,
                        'aten::embedding_bag', embedding_bag_flops,
                        'aten::baddbmm', baddbmm_flops,
                        'aten::scaled_dot_product_attention', sdpa_flops)
    flops.unsupported_ops_warnings(False)
    flops.uncalled_modules_warnings(False)
    flops.tracer_warnings('none')
    flops.total()  # runs the trace
    return flops


def _tensors(out) -> List[torch.Tensor]:
    """Every tensor in a nested output (traces return tensors only)."""
    if isinstance(out, torch.Tensor):
        return [out]
    if isinstance(out, dict):
        out = list(out.values())
    if isinstance(out, (list, tuple)):
        return [t for o in out for t in _tensors(o)]
    return []


def preprocessed_input(model, h: int, w: int):
    """One (1, 3, H', W') input as the data preprocessor makes it and its DetDataSample."""
    data = synthetic_frame(model, h, w)
    return data['inputs'][:, 0], data['data_samples'][0][0]


def _fmt_ops(ops: Dict[str, int]) -> str:
    """The uncounted ops that carry compute (not elementwise/shape ops)."""
    real = {k: v for k, v in ops.items() if not CONVENTION_ZERO.match(k)}
    return ', '.join(f'{k} x{v}' for k, v in sorted(real.items())) or 'none'


def main(argv=None):
    args = parse_args(argv)
    h, w = args.shape
    detector = OnlineVideoDetector(args.config, None, 'cpu', args.cfg_options)
    model, adapter, head = detector.model, detector.model.adapter, detector.model.ssga_head
    base = model.detector
    image, sample = preprocessed_input(model, h, w)
    pad_h, pad_w = image.shape[-2:]

    with torch.no_grad():
        base_flops = analyse(
            model, lambda x: tuple(_tensors(base(x, [sample], mode='tensor'))), (image, ))
        frame, _ = adapter.frame_objects(adapter.extract_feat(image), [sample])
        inside_flops = analyse(model, lambda x: tuple(_tensors(vars(adapter.frame_objects(
            adapter.extract_feat(x), [sample])[0]))), (image, ))
    base_params = parameter_count(base)
    by_module = base_flops.by_module()
    base_total = base_flops.total()
    parts = [(name, by_module.get(f'owner.detector.{name}', 0), base_params.get(name, 0))
             for name in ('backbone', 'neck') if hasattr(base, name)]
    rest = (base_total - sum(p[1] for p in parts),
            base_params[''] - sum(p[2] for p in parts))

    num_objects, dims = frame.embeds.shape[1:]
    neighbour = head.remember(frame.feats, frame, adapter, 0)
    with torch.no_grad():  # once per frame: what the memory keeps (box embeddings, tables)
        remember_flops = analyse(model, lambda boxes: tuple(_tensors(vars(head.remember(
            frame.feats, dataclasses.replace(frame, boxes_xyxy=boxes), adapter, 0)))),
            (frame.boxes_xyxy, )).total()
    cumulative = [0]
    head_unsupported = {}
    for k in range(1, head.num_stages + 1):
        run = (lambda embeds, k=k: tuple(o['embeds'] for o in head(
            _with_embeds(frame, embeds), [neighbour] * k, adapter)))
        with torch.no_grad():
            stage_flops = analyse(model, run, (frame.embeds, ))
        cumulative.append(stage_flops.total())
        head_unsupported = dict(stage_flops.unsupported_ops())
    head_params = parameter_count(head)
    stage_params = [head_params.get(f'stages.{i}', 0) for i in range(head.num_stages)]

    g = lambda f: f'{f / GIGA:.3f} GFLOPs'  # noqa: E731
    m = lambda p: f'{p / MEGA:.3f} M params'  # noqa: E731
    print(f'Input {h}x{w} (padded to {pad_h}x{pad_w}), batch 1; FLOPs = multiply-adds '
          '(fvcore convention), counted by mmengine.analysis.FlopAnalyzer')
    print(f'Base detector {type(base).__name__}: {g(base_total)}, {m(base_params[""])}')
    for name, flops, params in parts:
        print(f'  {name}: {g(flops)}, {m(params)}')
    print(f'  rest (transformer / RPN + RoI head; tensor mode, no post-processing): '
          f'{g(rest[0])}, {m(rest[1])}')
    print(f'  as SSGA runs it (features + the objects its adapter hands the head): '
          f'{g(inside_flops.total())}')
    reads = ('the matched neighbour objects\' kept embeddings' if head.roi_extractor is None
             else f'RoI {head.roi_extractor.roi_layers[0].output_size} from '
                  f'{head.num_levels} levels, roi_source={head.roi_source}')
    print(f'SSGA head {type(head).__name__}: {head.num_stages} stages on {num_objects} '
          f'objects of {dims} dims, local features: {reads}')
    print(f'  remember (once per frame: what the memory keeps of it): {g(remember_flops)}')
    for i in range(head.num_stages):
        print(f'  stage {i + 1}: {g(cumulative[i + 1] - cumulative[i])}, {m(stage_params[i])}')
    head_flops = remember_flops + cumulative[-1]
    print(f'  remember + all {head.num_stages} stages: {g(head_flops)}, {m(head_params[""])} '
          f'({100 * head_flops / max(base_total, 1):.1f}% of the base detector\'s FLOPs, '
          f'{100 * head_params[""] / max(base_params[""], 1):.1f}% of its parameters)')
    print(f'Base + SSGA head, all stages: {g(base_total + head_flops)}')
    print('Counted with formulas added here: mmcv RoIAlign (4 x sampling_ratio^2 per output '
          'value) and the weighted gather that computes it in the head (embedding_bag, one '
          'per index and channel), scaled_dot_product_attention (QK^T + AV), baddbmm (as bmm); '
          'grid_sample as '
          '4 per output value (the CPU path of MultiScaleDeformableAttention)')
    print(f'Not counted (compute ops without a FLOP formula, count 0) in the base detector: '
          f'{_fmt_ops(base_flops.unsupported_ops())}; in the SSGA head: '
          f'{_fmt_ops(head_unsupported)}')
    print('Not counted by convention: elementwise ops, activations, softmax, pooling, '
          'indexing; post-processing (top-k, NMS). Custom CUDA ops (e.g. '
          'MultiScaleDeformableAttention\'s kernel when traced on GPU) would be listed above.')


def _with_embeds(frame, embeds):
    """``frame`` with ``embeds`` as its object embeddings (so the trace starts there)."""
    frame = copy.copy(frame)
    frame.embeds = embeds
    return frame


if __name__ == '__main__':
    main()
