"""Spatially modulated co-attention (SMCA, Gao et al., ICCV 2021, arXiv 2101.07448), single
scale, on mmdet 3.x's DETR decoder layers.

Every decoder query ``q`` has a learned reference point ``r_q`` (logits of a normalised (x, y),
an MLP over its positional query embedding). In each decoder layer the query predicts an
offset ``d`` to it in logit space and per-head scales ``(s_w, s_h)`` in (0, 1)::

    c = sigmoid(r_q + d)                              # normalised centre (c_w, c_h)
    log G_h(i, j) = -(i - c_w)^2 / (beta * s_w,h^2) - (j - c_h)^2 / (beta * s_h,h^2)

over the normalised coordinates (i, j) of the feature-map cells (cell centres, normalised by
each image's valid, unpadded extent, as the boxes are), and ``log G_h`` is added to head h's
cross-attention logits before the softmax. G is 1 (log 0) at the centre. The centre is also the
query's box reference: the head predicts ``box = sigmoid(reg + [logit(c), 0, 0])``, so box losses
pull the centre onto its object (``SMCADETRHead``).

The layer keeps the parameters of mmdet's ``DetrTransformerDecoderLayer`` under the same names
(``self_attn``, ``cross_attn``, ``ffn``, ``norms``), so a plain DETR checkpoint loads into it
with only the SMCA predictors (``centre_offset``, ``scale_fc``, ``ref_point_head``) missing.
"""
from typing import Optional, Tuple

import torch
from mmcv.cnn import Linear, build_norm_layer
from mmdet.models.layers import DetrTransformerDecoder, DetrTransformerDecoderLayer
from mmdet.models.layers.transformer.utils import MLP
from torch import Tensor, nn
from torch.nn import ModuleList

# Floor of the log weight map: far keys are effectively masked out, and a map that reaches
# fp16 (about -65504) cannot overflow to -inf, which could leave a query no key at all.
LOG_MAP_FLOOR = -1e4


def feature_coords(batch_size: int, height: int, width: int, mask: Optional[Tensor] = None,
                   device=None) -> Tensor:
    """Normalised (x, y) of the centres of an ``height x width`` feature map's cells,
    (B, height * width, 2), row-major like ``feat.flatten(2)``. ``mask`` (B, height * width or
    B, height, width; True = padding) normalises each image by its own valid extent, so the
    coordinates match boxes normalised by ``img_shape``; padded cells get coordinates > 1."""
    if mask is None:
        valid = torch.ones(batch_size, height, width, device=device)
    else:
        valid = (~mask.bool()).reshape(batch_size, height, width).float()
    # the valid region is the top-left rectangle: its extent is the first row/column's count
    valid_w = valid[:, :1, :].sum(-1, keepdim=True).clamp(min=1)  # (B, 1, 1)
    valid_h = valid[:, :, :1].sum(-2, keepdim=True).clamp(min=1)
    ys, xs = torch.meshgrid(
        torch.arange(height, dtype=torch.float32, device=valid.device) + 0.5,
        torch.arange(width, dtype=torch.float32, device=valid.device) + 0.5, indexing='ij')
    x = xs[None] / valid_w
    y = ys[None] / valid_h
    return torch.stack((x, y), -1).reshape(batch_size, height * width, 2)


def smca_log_weight_map(centres: Tensor, scales: Tensor, coords: Tensor,
                        beta: float) -> Tensor:
    """log G per head, (B, num_heads, Q, K).

    Args:
        centres: (B, Q, 2) normalised (c_w, c_h), shared by the heads, or (B, Q, num_heads, 2).
        scales: (B, Q, num_heads, 2) positive (s_w, s_h).
        coords: (B, K, 2) normalised (x, y) of the keys (``feature_coords``).
        beta: the bandwidth factor of the paper's G.
    """
    if centres.dim() == 3:
        centres = centres[:, :, None]
    diff = coords[:, None, None] - centres[:, :, :, None]  # (B, Q, H, K, 2)
    log_map = -(diff.pow(2) / (beta * scales[:, :, :, None].pow(2))).sum(-1)
    return log_map.clamp(min=LOG_MAP_FLOOR).permute(0, 2, 1, 3)  # (B, H, Q, K)


class SMCATransformerDecoderLayer(DetrTransformerDecoderLayer):
    """mmdet's DETR decoder layer whose cross-attention is spatially modulated.

    Args:
        beta (float): bandwidth factor of G (see module doc). With normalised coordinates and
            the scales starting at 0.5, beta = 1 starts every head at a standard deviation of
            about a third of the image; smaller beta starts sharper. Defaults to 1.0.
        init_scale (float): the scales' value at initialisation, in (0, 1). Defaults to 0.5.
        **kwargs: ``DetrTransformerDecoderLayer``'s arguments.
    """

    def __init__(self, *args, beta: float = 1.0, init_scale: float = 0.5, **kwargs) -> None:
        if beta <= 0:
            raise ValueError(f'beta must be positive, got {beta}')
        if not 0 < init_scale < 1:
            raise ValueError(f'init_scale must lie in (0, 1), got {init_scale}')
        self.beta = float(beta)
        self.init_scale = float(init_scale)
        super().__init__(*args, **kwargs)

    def _init_layers(self) -> None:
        super()._init_layers()
        self.num_heads = self.cross_attn.num_heads
        # offset of the centre from the query's reference point, in logit space
        self.centre_offset = MLP(self.embed_dims, self.embed_dims, 2, 2)
        # per-head (s_w, s_h), through a sigmoid
        self.scale_fc = Linear(self.embed_dims, 2 * self.num_heads)

    def reset_spatial_prior(self) -> None:
        """Centres start at the reference points and every head's scales at ``init_scale``
        (called after the detector's xavier initialisation of the decoder)."""
        last = self.centre_offset.layers[-1]
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        nn.init.zeros_(self.scale_fc.weight)
        nn.init.constant_(self.scale_fc.bias, torch.logit(torch.tensor(self.init_scale)).item())

    def spatial_prior(self, query: Tensor, query_pos: Tensor,
                      reference_logits: Tensor) -> Tuple[Tensor, Tensor]:
        """Centres (B, Q, 2) and per-head scales (B, Q, num_heads, 2) predicted by the
        co-attention's queries (``query`` after self-attention, plus ``query_pos``)."""
        q = query if query_pos is None else query + query_pos
        centres = (reference_logits + self.centre_offset(q)).sigmoid()
        scales = self.scale_fc(q).sigmoid().unflatten(-1, (self.num_heads, 2))
        return centres, scales

    def forward(self, query: Tensor, key: Tensor = None, value: Tensor = None,
                query_pos: Tensor = None, key_pos: Tensor = None,
                self_attn_mask: Tensor = None, key_padding_mask: Tensor = None,
                key_coords: Tensor = None, reference_logits: Tensor = None,
                **kwargs) -> Tuple[Tensor, Tensor]:
        """As ``DetrTransformerDecoderLayer.forward``, plus ``key_coords`` (B, K, 2) and
        ``reference_logits`` (B, Q, 2); returns the queries (B, Q, D) and this layer's
        centres (B, Q, 2)."""
        query = self.self_attn(
            query=query, key=query, value=query, query_pos=query_pos, key_pos=query_pos,
            attn_mask=self_attn_mask, **kwargs)
        query = self.norms[0](query)
        centres, scales = self.spatial_prior(query, query_pos, reference_logits)
        log_map = smca_log_weight_map(centres, scales, key_coords, self.beta)
        if key_padding_mask is not None:  # merged here: one float mask, no mixed mask types
            log_map = log_map.masked_fill(key_padding_mask[:, None, None, :].bool(),
                                          float('-inf'))
        # (B * num_heads, Q, K), batch-major as nn.MultiheadAttention splits heads
        attn_mask = log_map.flatten(0, 1).to(query.dtype)
        query = self.cross_attn(
            query=query, key=key, value=value, query_pos=query_pos, key_pos=key_pos,
            attn_mask=attn_mask, **kwargs)
        query = self.norms[1](query)
        query = self.ffn(query)
        query = self.norms[2](query)
        return query, centres


class SMCATransformerDecoder(DetrTransformerDecoder):
    """DETR's decoder with ``SMCATransformerDecoderLayer`` layers and the queries' reference
    points. Returns the hidden states (num_layers, B, Q, D) and every layer's centres
    (num_layers, B, Q, 2) — the box references of that layer's predictions (both only for the
    last layer when ``return_intermediate`` is False)."""

    def _init_layers(self) -> None:
        self.layers = ModuleList([
            SMCATransformerDecoderLayer(**self.layer_cfg) for _ in range(self.num_layers)])
        self.embed_dims = self.layers[0].embed_dims
        self.post_norm = build_norm_layer(self.post_norm_cfg, self.embed_dims)[1]
        self.ref_point_head = MLP(self.embed_dims, self.embed_dims, 2, 3)

    def reset_spatial_prior(self) -> None:
        for layer in self.layers:
            layer.reset_spatial_prior()

    def forward(self, query: Tensor, key: Tensor, value: Tensor, query_pos: Tensor,
                key_pos: Tensor, key_padding_mask: Tensor, key_coords: Tensor,
                **kwargs) -> Tuple[Tensor, Tensor]:
        reference_logits = self.ref_point_head(query_pos)  # (B, Q, 2)
        hidden, centres = [], []
        for layer in self.layers:
            query, layer_centres = layer(
                query, key=key, value=value, query_pos=query_pos, key_pos=key_pos,
                key_padding_mask=key_padding_mask, key_coords=key_coords,
                reference_logits=reference_logits, **kwargs)
            if self.return_intermediate:
                hidden.append(self.post_norm(query))
                centres.append(layer_centres)
        if self.return_intermediate:
            return torch.stack(hidden), torch.stack(centres)
        return self.post_norm(query)[None], layer_centres[None]
