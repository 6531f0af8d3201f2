"""RoI features of a neighbour frame for the stages: mmdet's ``SingleRoIExtractor`` with mmcv's
``RoIAlign`` (average pooling), the same numbers computed as one weighted gather.

Why not mmcv's op: its CPU kernel loops over RoIs and channels one value at a time, so a stage
that samples a few hundred RoIs spends most of its time there although the sampling is a small
share of its FLOPs. Each RoIAlign output value is a fixed weighted sum of at most
4 x sampling_ratio^2 feature-map pixels (bilinear weights of every sample point, divided by the
number of samples), so with the feature maps channel-last, (pixels, C), all RoIs of all levels
are one ``F.embedding_bag`` call (mode 'sum', per-sample weights) over the levels' pixels: every
output bin reads whole C-vectors, contiguous in memory, and the per-RoI work is a few
vectorised index computations instead of a loop of kernel calls over the levels. The weights and indices follow mmcv's kernel exactly (sample
positions, the -0.5 offset of ``aligned``, the clamping at the borders and zero beyond one pixel
outside the map) and the levels follow mmdet's ``map_roi_levels``.

Training reads the gradient of that gather, a scatter-add of the bins' gradients into the
pixels; torch's own backward of ``embedding_bag`` (and mmcv's RoIAlign backward) is slower on
the CPU than the forward by an order of magnitude, so ``weighted_gather`` computes it as one
sparse (pixels x bins) matrix product. ``GatherRoIExtractor`` puts all of it behind mmdet's
``SingleRoIExtractor`` interface, for training a two-stage base detector on the CPU.
"""
from typing import Optional, Sequence, Tuple

import torch
import torch.nn.functional as F
from mmdet.models.roi_heads.roi_extractors import SingleRoIExtractor
from mmdet.registry import MODELS
from torch import Tensor, nn


def one_pixel_table(feats: Sequence[Tensor], out: Optional[Tensor] = None) -> Tuple[Tensor, ...]:
    """The levels (B, C, h_l, w_l) copied into one channel-last buffer, level after level:
    the same shapes and values, returned as views of it, so that ``pixel_table`` reads all
    of them as one (sum_l B*h_l*w_l, C) table without copying. ``out``: a table no one
    reads any more (``shared_table`` of a dropped memory entry) to write into when it has
    the size, dtype and device (see ``channel_last_copy``)."""
    buffer = channel_last_copy(feats, out)
    views, start = [], 0
    for f in feats:
        b, c, h, w = f.shape
        views.append(buffer[start:start + b * h * w].view(b, h, w, c).permute(0, 3, 1, 2))
        start += b * h * w
    return tuple(views)


def pixel_table(feats: Sequence[Tensor]) -> Tensor:
    """(sum_l B*h_l*w_l, C): the pixels of every level (B, C, h_l, w_l), channel-last, level
    after level; a view when ``one_pixel_table`` made the levels, else a copy."""
    table = shared_table(feats)
    return channel_last_copy(feats) if table is None else table


def shared_table(feats: Sequence[Tensor]) -> Optional[Tensor]:
    """The (sum_l B*h_l*w_l, C) buffer the levels are views of when ``one_pixel_table``
    made them, else None."""
    c = feats[0].shape[1]
    first = feats[0]
    offset = first.storage_offset()
    for f in feats:
        if not (f.is_contiguous(memory_format=torch.channels_last)
                and f.untyped_storage().data_ptr() == first.untyped_storage().data_ptr()
                and f.storage_offset() == offset):
            return None
        offset += f.numel()
    rows = sum(f.numel() for f in feats) // c
    return first.as_strided((rows, c), (c, 1), first.storage_offset())


def channel_last_copy(feats: Sequence[Tensor], out: Optional[Tensor] = None) -> Tensor:
    """(sum_l B*h_l*w_l, C): the levels' pixels copied channel-last, level after level, each
    image's level written into its rows of one buffer as the transpose of its (C, h*w)
    matrix (``transpose_into``); writing in place reads each level once (a concatenation
    first would copy all of them twice).

    Into ``out`` when it is a (rows, C) table of the same dtype and device that may be
    written here (an inference tensor only in inference mode; then returned), else into a new
    one: a frame's table at R-50 sizes (256 channels at 600x1000, ~50 MB) is fresh memory the
    system maps page by page on first write, which costs about twice the copy itself."""
    c = feats[0].shape[1]
    rows = sum(f.numel() for f in feats) // c
    if not (out is not None and out.shape == (rows, c) and out.dtype == feats[0].dtype
            and out.device == feats[0].device and out.is_contiguous()
            and (not out.is_inference() or torch.is_inference_mode_enabled())):
        out = feats[0].new_empty(rows, c)
    start = 0
    for f in feats:
        h, w = f.shape[2:]
        for image in f:  # (C, h, w)
            transpose_into(out[start:start + h * w], image.reshape(c, h * w))
            start += h * w
    return out


# transpose_into's tiles: TILE_PIXELS pixels of all channels (16 KB at 256 channels) are
# transposed while they stay in the L1 cache; a pass goes through at most PASS_BYTES of tiles,
# which stay in the L2 cache and which the allocator keeps from pass to pass. Matrices below
# TILED_BYTES stay in the caches, where ATen's own loop is as fast.
TILE_PIXELS = 16
PASS_BYTES = 2**20
TILED_BYTES = 2**20


def transpose_into(out: Tensor, src: Tensor) -> None:
    """Writes the (C, P) matrix ``src`` transposed into the contiguous (P, C) ``out``. On the
    CPU ATen copies a transposed matrix in a blocked loop on one thread whatever torch's
    thread count, and a permuted copy value by value misses the cache at every channel; with
    more than one thread a large matrix is copied by two copies that each read and write runs
    of contiguous values, (C, P) -> tiles (P/16, C, 16), then each tile (C, 16) -> (16, C),
    both vectorised on torch's threads (with one, ATen's loop is the faster; on a GPU ATen's
    copy is one kernel). Same values, same gradients."""
    c, p = src.shape
    if not (src.device.type == 'cpu' and torch.get_num_threads() > 1
            and src.numel() * src.element_size() >= TILED_BYTES):
        out.copy_(src.t())
        return
    whole = p - p % TILE_PIXELS
    step = max(TILE_PIXELS,
               PASS_BYTES // (c * src.element_size()) // TILE_PIXELS * TILE_PIXELS)
    for a in range(0, whole, step):
        n = min(step, whole - a) // TILE_PIXELS  # tiles in this pass
        tiles = src.new_empty(n, c, TILE_PIXELS)
        tiles.copy_(src[:, a:a + n * TILE_PIXELS].view(c, n, TILE_PIXELS).transpose(0, 1))
        out[a:a + n * TILE_PIXELS].view(n, TILE_PIXELS, c).copy_(tiles.transpose(1, 2))
    if whole < p:  # the last p % 16 pixels
        out[whole:].copy_(src[:, whole:].t())


class GatherRoIAlign(nn.Module):
    """Args:
        extractor: an mmdet ``SingleRoIExtractor`` whose layers are mmcv ``RoIAlign`` with
            ``pool_mode='avg'`` (its settings are read, not its forward); ``unsupported``
            says why an extractor is not one. ``sampling_ratio`` 0 (mmdet's R-CNN default)
            samples ceil(bin size) points per bin and axis, as mmcv does, each RoI its own
            count: the bags are padded to the largest count with zero weights.
        sampling_ratio (int, optional): samples per bin and axis instead of the extractor's
            (an approximation of its features, for a caller that measured it); None: its own.
    """

    def __init__(self, extractor: nn.Module, sampling_ratio: Optional[int] = None):
        super().__init__()
        reason = self.unsupported(extractor)
        if reason:
            raise ValueError(f'GatherRoIAlign: {reason}; use roi_align=\'mmcv\'')
        layer = extractor.roi_layers[0]
        self.output_size = tuple(layer.output_size)
        self.sampling_ratio = int(layer.sampling_ratio if sampling_ratio is None
                                  else sampling_ratio)
        if self.sampling_ratio < 0:
            raise ValueError(f'GatherRoIAlign: sampling_ratio={self.sampling_ratio}, 0 or more')
        self.aligned = bool(layer.aligned)
        self.strides = tuple(float(s) for s in extractor.featmap_strides)
        self.finest_scale = float(extractor.finest_scale)

    @staticmethod
    def unsupported(extractor: nn.Module) -> Optional[str]:
        """Why ``extractor`` cannot be computed here, or None."""
        if not isinstance(extractor, SingleRoIExtractor):
            return f'{type(extractor).__name__} is not a SingleRoIExtractor'
        if getattr(extractor, 'roi_scale_factor', None) is not None:
            return 'roi_scale_factor is not supported'
        for layer in extractor.roi_layers:
            if type(layer).__name__ != 'RoIAlign':
                return f'roi_layer {type(layer).__name__} is not RoIAlign'
            if layer.output_size[0] != layer.output_size[1]:
                return f'RoIAlign output_size {layer.output_size} is not square'
            if getattr(layer, 'pool_mode', 'avg') != 'avg':
                return f'RoIAlign(pool_mode={layer.pool_mode!r}): only avg pooling'
            if layer.sampling_ratio < 0:
                return f'RoIAlign(sampling_ratio={layer.sampling_ratio}): 0 or more'
        if len({(lay.sampling_ratio, lay.aligned, tuple(lay.output_size))
                for lay in extractor.roi_layers}) > 1:
            return 'RoIAlign layers with different settings per level'
        return None

    def map_levels(self, rois_t: Tensor) -> Tensor:
        """mmdet's ``SingleRoIExtractor.map_roi_levels`` (the same operations): the level
        of each roi, from the rois transposed, (5, M)."""
        wh = rois_t[3:] - rois_t[1:3]
        scale = torch.sqrt(wh.prod(0))
        levels = torch.floor(torch.log2(scale / self.finest_scale + 1e-6))
        return levels.clamp_(min=0, max=len(self.strides) - 1).long()

    def forward(self, feats: Sequence[Tensor], rois: Tensor) -> Tensor:
        """feats: levels (B, C, h_l, w_l), any memory format (``one_pixel_table``'s levels
        avoid every copy); rois: (M, 5) batch index, x1 y1 x2 y2 in input pixels.
        Returns (M, C, S, S), channels-last in memory.

        The rois are read transposed, one row per coordinate, and every op below runs
        along them: at the few dozen rois of a memory's re-embedding each op costs its
        dispatch more than its arithmetic, so the code takes as few ops as it can."""
        feats = tuple(feats[:len(self.strides)])
        rois = rois.detach()  # as mmcv's op: no gradient to the boxes
        sh, sw = self.output_size
        c = feats[0].shape[1]
        if not len(rois):
            return feats[0].new_zeros(0, sh, sw, c).permute(0, 3, 1, 2)
        geometry, rows = self.level_table(feats, rois)
        rois_t = rois.t()  # (5, M)
        if len(feats) > 1:
            levels = self.map_levels(rois_t)
            geometry, rows = geometry.index_select(1, levels), rows.index_select(1, levels)
        else:
            geometry, rows = geometry.expand(-1, len(rois)), rows.expand(-1, len(rois))
        # the pixel-table row where each roi's image starts on its level
        first = rows[0] if len(feats[0]) == 1 else rows[0] + rois_t[0].to(rows.dtype) * rows[1]
        idx, weights = self.bilinear_bags(rois_t[1:], geometry[0], geometry[1:], first, rows[2])
        out = weighted_gather(pixel_table(feats), idx, weights)
        return out.view(len(rois), sh, sw, c).permute(0, 3, 1, 2)

    def level_table(self, feats: Sequence[Tensor], rois: Tensor) -> Tuple[Tensor, Tensor]:
        """Per level, as columns: (3, L) spatial scale, width and height in the rois' dtype,
        and (3, L) integers, the level's first row in the pixel table, its pixels per image
        and its width; kept while the feature shapes stay the same, as they do frame after
        frame of a video. The integers are int32 (half the bytes to move for the gather's
        indices) unless the table has 2^31 rows or more."""
        key = (tuple(f.shape for f in feats), rois.device, rois.dtype)
        if getattr(self, '_level_key', None) != key:
            geometry, rows, start = [], [], 0
            for stride, f in zip(self.strides, feats):
                b, _, h, w = f.shape
                geometry.append([1 / stride, w, h])
                rows.append([start, h * w, w])
                start += b * h * w
            index_dtype = torch.int32 if start < 2**31 else torch.long
            self._level_key = key
            # 1 / stride rounded from float64, as mmcv's spatial_scale is a Python float
            self._level_geometry = torch.tensor(geometry, dtype=torch.float64).t().to(
                rois.device, rois.dtype).contiguous()
            self._level_rows = torch.tensor(rows, dtype=index_dtype,
                                            device=rois.device).t().contiguous()
        return self._level_geometry, self._level_rows

    def bilinear_bags(self, boxes: Tensor, scale: Tensor, wh: Tensor, first: Tensor,
                      width: Tensor) -> Tuple[Tensor, Tensor]:
        """For M rois' x1 y1 x2 y2 ``boxes`` (4, M), each on a level of (M,) spatial
        ``scale``, (2, M) width and height ``wh`` and (M,) ``width`` in pixels whose pixels
        of the roi's image start at row ``first`` (M,) of the pixel table: (M*S*S, 4*r*r)
        pixel-table rows and their weights, as mmcv's ``roi_align`` CPU/CUDA kernels place
        and weigh the r x r bilinear samples of each bin (and average them): r =
        ``sampling_ratio``, or the largest of the RoIs' own counts when it is 0 (adaptive)."""
        size = self.output_size[0]
        boxes = boxes * scale - (0.5 if self.aligned else 0.0)
        start = boxes[:2]
        extent = boxes[2:] - start
        if not self.aligned:  # mmcv's legacy mode: rois at least one pixel wide
            extent = extent.clamp(min=1)
        bin_size = extent / size
        # mmcv's adaptive count: ceil(roi extent / bins) samples per bin along each axis
        counts = None if self.sampling_ratio > 0 else torch.ceil(bin_size)
        r = self.sampling_ratio or max(int(counts.max()), 1)
        steps = self.fixed_steps(boxes) if counts is None else None
        # x then y, each (S*r, 2, M): the rois last, so that every op below runs along them
        (x_idx, y_idx), (x_wts, y_wts) = _axis_samples(start, bin_size, size, counts, r, wh,
                                                       first.dtype, steps)
        m, k = boxes.shape[1], 2 * r  # k: a bin's samples and their 2 corners along one axis
        rows = first + y_idx * width
        # (Sy, Sx, ky, kx, M): every sample's 4 corners; bag (m, sy, sx) is row m of the
        # 2-D transpose, its 4 r^2 entries in (ry, y corner, rx, x corner) order
        idx = rows.view(size, 1, k, 1, m) + x_idx.view(1, size, 1, k, m)
        wts = y_wts.view(size, 1, k, 1, m) * x_wts.view(1, size, 1, k, m)
        return (idx.view(-1, m).t().reshape(m * size * size, k * k),
                wts.view(-1, m).t().reshape(m * size * size, k * k))

    def fixed_steps(self, like: Tensor) -> Tensor:
        """(S*r, 1): where the r samples of each of the S bins lie, in bins from the roi's
        start, with a fixed ``sampling_ratio`` r; made once per dtype and device."""
        key = (like.dtype, like.device)
        if getattr(self, '_steps_key', None) != key:
            r, bins = self.sampling_ratio, self.output_size[0]
            slot = torch.arange(r, device=like.device, dtype=like.dtype)
            bin_start = torch.arange(bins, device=like.device, dtype=like.dtype)[:, None]
            self._steps_key, self._steps = key, (bin_start + (slot + 0.5) / r).view(-1, 1)
        return self._steps


def _axis_samples(start: Tensor, bin_size: Tensor, bins: int, counts: Optional[Tensor],
                  r: int, length: Tensor, index_dtype: torch.dtype,
                  steps: Optional[Tensor] = None):
    """Along the axes of a level ``length`` (A, M) pixels long: for (A, M) roi starts, bin
    sizes and sample counts per bin (None: r everywhere, at ``steps`` (bins * r, 1); else
    at most r), the two neighbouring pixel indices (``index_dtype``) of each of the r sample
    slots of each bin and their bilinear weights divided by the count,
    (A, bins * r, 2, M) each; weights are zero for the slots beyond an RoI's count and for
    samples more than one pixel outside the map, as in mmcv's ``bilinear_interpolate``."""
    start, bin_size, length = start[:, None], bin_size[:, None], length[:, None]  # (A, 1, M)
    if counts is None:  # (bins * r, 1) the same slots for every roi
        share = 1.0 / r
    else:  # (A, bins * r, M): each roi's own count per axis
        slot = torch.arange(r, device=start.device, dtype=start.dtype)
        bin_start = torch.arange(bins, device=start.device, dtype=start.dtype)[:, None]
        counts = counts[:, None]
        per_bin = counts[:, None].clamp(min=1)  # (A, 1, 1, M)
        steps = (bin_start[..., None] + (slot[:, None] + 0.5) / per_bin).flatten(1, 2)
        share = ((slot[:, None] < counts) / counts.clamp(min=1)).repeat(1, bins, 1)
    pos = start + steps * bin_size  # (A, bins * r, M)
    last = length - 1
    # length = last + 1 exactly (integer pixel counts)
    share = ((pos >= -1.0) & (pos <= length)) * share
    pos = pos.clamp_(min=0)
    low = torch.minimum(pos.floor(), last)  # mmcv: at the last pixel both corners are it,
    before_last = low < last  # with weights 1 and 0
    frac = (pos - low) * before_last * share
    idx = torch.stack([low, low + before_last], -2).to(index_dtype)
    wts = torch.stack([share - frac, frac], -2)
    return idx, wts


def weighted_gather(table: Tensor, idx: Tensor, weights: Tensor) -> Tensor:
    """(R, C): row r is sum_k weights[r, k] * table[idx[r, k]], for a (T, C) table and (R, K)
    indices and weights; differentiable in ``table`` (not in the indices or weights, which
    come from the boxes, as mmcv's RoIAlign gives no box gradient)."""
    weights = weights.detach().to(table.dtype)
    if not (table.requires_grad and torch.is_grad_enabled()):
        return F.embedding_bag(idx, table, per_sample_weights=weights, mode='sum')
    return _WeightedGather.apply(table, idx, weights)


class _WeightedGather(torch.autograd.Function):
    """``weighted_gather`` with its table gradient as one CSR (T x R) matrix product: the
    transposed gather, its non-zero weights sorted by table row."""

    @staticmethod
    def forward(ctx, table: Tensor, idx: Tensor, weights: Tensor) -> Tensor:
        ctx.save_for_backward(idx, weights)
        ctx.rows = table.shape[0]
        return F.embedding_bag(idx, table, per_sample_weights=weights, mode='sum')

    @staticmethod
    def backward(ctx, grad: Tensor):
        idx, weights = ctx.saved_tensors
        bags, k = idx.shape
        flat_idx, flat_w = idx.flatten().long(), weights.flatten()
        keep = flat_w != 0  # the padded slots and the samples outside the map
        flat_idx, flat_w = flat_idx[keep], flat_w[keep]
        bag = torch.arange(bags, device=idx.device).repeat_interleave(k)[keep]
        flat_idx, order = torch.sort(flat_idx)
        crow = flat_idx.new_zeros(ctx.rows + 1)
        crow[1:] = torch.bincount(flat_idx, minlength=ctx.rows).cumsum(0)
        transposed = torch.sparse_csr_tensor(crow, bag[order], flat_w[order],
                                             size=(ctx.rows, bags), check_invariants=False)
        return transposed @ grad.contiguous(), None, None


@MODELS.register_module()
class GatherRoIExtractor(SingleRoIExtractor):
    """mmdet's ``SingleRoIExtractor`` (same config, no parameters: checkpoints are the same)
    with its mmcv ``RoIAlign`` layers computed by ``GatherRoIAlign``: the same features and
    feature gradients, several times faster forward and backward on the CPU, where a
    two-stage detector's training otherwise spends about half its time in mmcv's kernel.
    Its ``roi_layer`` must be what ``GatherRoIAlign`` supports (avg pooling, one setting for
    all levels); ``roi_scale_factor`` is not supported."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.gather = GatherRoIAlign(self)

    def forward(self, feats: Tuple[Tensor], rois: Tensor,
                roi_scale_factor: Optional[float] = None) -> Tensor:
        if roi_scale_factor is not None:
            raise ValueError('GatherRoIExtractor does not support roi_scale_factor')
        return self.gather(feats, rois)  # it reads the extractor's levels only
