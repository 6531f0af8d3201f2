"""One stage of spatial global-local aggregation (the paper's A, Eq. 5-6).

    G_i  = P(dE_{i-1})                      global tokens of the current frame: key and value
    L_i  = R(boxes_i, F_i, beta_i)          local RoI features in the neighbour frame: query
    dE_i = sigma(G(M(L_i, G_i), dE_{i-1}))  cross-attention, residual combine, MLP
    C_i  = N_cls(dE_i);  box delta_i = N_box(dE_i)

M is a transformer decoder's cross-attention block, L_i + Attn(L_i, G_i, G_i), as in REGO (whose
implementation the paper follows): the query keeps its own content. A bare Attn(L_i, G_i, G_i)
only re-mixes the current frame's embeddings, so the neighbour's appearance (the sharp texture
a blurred object lacks) would reach dE_i only through attention weights; on the ToyVID study
the bare form gained far less on degraded frames than this block (see the study report).

The two residual branches and the box regressor end in zero-initialised layers, and the
classifier is the base detector's last classifier plus a zero-initialised per-stage correction,
so an untrained stage returns the base prediction unchanged (whenever the base weights are
loaded): training starts from the base detector's accuracy instead of from noise.
"""
import contextlib
from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.profiler import record_function

# Labels of a stage's parts in torch.profiler traces (tools/analysis_tools/benchmark.py
# --breakdown).
LOCAL, GLOBAL, ATTENTION, SIGMA, HEADS = (
    'ssga/local_projection', 'ssga/global_projection', 'ssga/attention', 'ssga/combine_sigma',
    'ssga/cls_reg')
NEIGHBOUR_EMBEDS = 'neighbour_embeds'
LOCAL_FEATURES = ('roi_conv', 'base_head', NEIGHBOUR_EMBEDS)


def profiled(label: str):
    """``record_function(label)`` while a torch profiler records, a no-op otherwise: entering
    a record_function dispatches an op whether or not anything records it, which costs about
    as much as one of a small stage's matmuls, some 30 times per frame."""
    if torch.autograd._profiler_enabled():
        return record_function(label)
    return contextlib.nullcontext()


class RoIProjection(nn.Conv2d):
    """The S x S grouped convolution that shrinks an RoI feature (M, C, S, S) to one H-vector
    (REGO's), computed as one batched matmul over the groups when the input is S x S: a
    convolution whose kernel covers its whole input is a matrix product per group, and CPU
    convolution kernels run a grouped one group by group and RoI by RoI. Same parameters as
    ``nn.Conv2d(C, H, S, groups=g)`` (checkpoints load unchanged), same result.

    A channel-last input (the gather's RoIs) is multiplied in its own order, (S, S, C/g) per
    RoI and group, by the kernel permuted to that order: regrouping it into the kernel's
    (C/g, S, S) order would copy every value on its own, while taking each group's channels
    out of channel-last moves runs of C/g values, and the kernel is the smaller tensor."""

    def forward(self, x: Tensor) -> Tensor:
        if (tuple(x.shape[-2:]) != self.kernel_size or self.padding != (0, 0)
                or self.dilation != (1, 1)):
            return super().forward(x)
        m, c, g = len(x), self.in_channels, self.groups
        weight = self.weight.view(g, self.out_channels // g, c // g, -1)  # (g, H/g, C/g, S*S)
        channel_last = x.permute(0, 2, 3, 1)  # (M, S, S, C)
        if channel_last.is_contiguous():  # a copy of runs of C/g values
            x = channel_last.reshape(m, -1, g, c // g)  # (M, S*S, g, C/g)
            x = x.permute(2, 0, 1, 3).reshape(g, m, -1)  # (g, M, S*S*C/g)
            weight = weight.permute(0, 3, 2, 1).reshape(g, x.shape[-1], -1)
        else:  # contiguous: a view
            x = x.reshape(m, g, -1).transpose(0, 1)  # (g, M, C/g*S*S)
            weight = weight.flatten(2).transpose(1, 2)  # (g, C/g*S*S, H/g)
        if self.bias is None:
            out = torch.bmm(x, weight)
        else:
            out = torch.baddbmm(self.bias.view(g, 1, -1), x, weight)  # (g, M, H/g)
        return out.transpose(0, 1).reshape(m, self.out_channels, 1, 1)


def cross_attention(attn: nn.MultiheadAttention, query: Tensor, memory: Tensor,
                    padding: Optional[Tensor] = None) -> Tensor:
    """``attn(query, memory, memory, key_padding_mask=padding, need_weights=False)[0]`` for a
    batch-first module with packed projections, in a handful of ops: its generic path (no
    fast path for cross-attention) spends more of a small stage's time checking and
    reshaping than computing. The same parameters, so checkpoints load unchanged.
    query (B, N, H), memory (B, M, H), padding (B, M) True for keys to leave out."""
    b, n, h = query.shape
    heads = attn.num_heads
    w_q, w_kv = attn.in_proj_weight.split([h, 2 * h])
    b_q, b_kv = attn.in_proj_bias.split([h, 2 * h])
    q = F.linear(query, w_q, b_q).view(b, n, heads, -1).transpose(1, 2)
    k, v = F.linear(memory, w_kv, b_kv).view(b, -1, 2, heads, h // heads).permute(
        2, 0, 3, 1, 4)  # 2 x (B, heads, M, H/heads)
    mask = None if padding is None else ~padding[:, None, None, :]  # True: attend
    out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask,
                                         dropout_p=attn.dropout if attn.training else 0.0)
    return attn.out_proj(out.transpose(1, 2).reshape(b, n, h))


class GlobalLocalStage(nn.Module):
    """Args:
        embed_dims (int): D, width of the object embeddings dE (the base detector's).
        hidden_dims (int): H, width the aggregation works in; below D for wide two-stage
            embeddings (1024-d R-CNN features) so that a stage stays cheap.
        feat_channels (int): C, channels of the neighbour feature maps F_i.
        roi_size (int): S, side of the RoIAlign output.
        num_heads (int): heads of the cross-attention M; also the groups of the S x S conv that
            shrinks an RoI feature to one H-vector (cheap: C*H*S*S/num_heads weights).
        cls_out_channels (int): outputs of the stage classifier (the base head's convention).
        ffn_ratio (int): hidden width of sigma as a multiple of H.
        dropout (float): dropout in M and sigma.
        local_features (str): what L_i is made from. 'roi_conv': the RoI feature
            (B*N, C, S, S) shrunk by an S x S grouped convolution (REGO's); 'base_head': the
            (B*N, D) embedding the base detector's own frozen box head gives that RoI, then
            a linear layer, so the neighbour's object reaches the stage in the space the
            base classifier reads instead of through new weights learnt on the finetune
            videos alone. 'neighbour_embeds': the same embedding of the neighbour's matching
            box, computed when that frame was current (``StepwiseGLAHead`` picks it), then
            the same linear layer.
        sigma_in_hidden (bool): run sigma on M's output in the hidden width H, before G
            brings it back to D (dE_i = dE_{i-1} + G(sigma(M))), instead of on the combined
            D-wide embedding (dE_i = sigma(G(M, dE_{i-1}))). With D = H both cost the same;
            for 1024-d R-CNN embeddings at H = 256 it takes sigma from 2 D * ffn_ratio * H
            weights to 2 ffn_ratio H^2 (the paper's sigma is the latter form; a changed
            model: train it and judge it on the study).
        linear_reg (bool): N_box as one linear layer D -> 4, the form of R-CNN's own
            ``fc_reg``, instead of an MLP D -> H -> 4 (the form of DETR's box heads); at
            D = 1024 the MLP is a sixth of a lean stage's weights.
    """

    def __init__(self, embed_dims: int, hidden_dims: int, feat_channels: int, roi_size: int,
                 num_heads: int, cls_out_channels: int, ffn_ratio: int = 4,
                 dropout: float = 0.0, sigma_in_hidden: bool = False,
                 local_features: str = 'roi_conv', linear_reg: bool = False):
        super().__init__()
        self.roi_size = roi_size
        if local_features not in LOCAL_FEATURES:
            raise ValueError(f'local_features must be one of {LOCAL_FEATURES}, '
                             f'got {local_features!r}')
        if local_features == 'roi_conv':  # R's output (B*N, C, S, S) -> (B*N, H)
            self.local_proj = nn.Sequential(
                RoIProjection(feat_channels, hidden_dims, roi_size, groups=num_heads),
                nn.Flatten(1), nn.LayerNorm(hidden_dims))
        else:  # a base embedding of the neighbour's object (B*N, D) -> (B*N, H)
            self.local_proj = nn.Sequential(nn.Linear(embed_dims, hidden_dims),
                                            nn.LayerNorm(hidden_dims))
        self.global_proj = nn.Sequential(  # P: (B, N, D) -> (B, N, H)
            nn.LayerNorm(embed_dims), nn.Linear(embed_dims, hidden_dims), nn.ReLU(inplace=True),
            nn.Linear(hidden_dims, hidden_dims))
        self.cross_attn = nn.MultiheadAttention(  # M
            hidden_dims, num_heads, dropout=dropout, batch_first=True)
        self.attn_norm = nn.LayerNorm(hidden_dims)
        self.combine = nn.Linear(hidden_dims, embed_dims)  # G, back to D for the residual
        self.sigma_in_hidden = sigma_in_hidden
        width = hidden_dims if sigma_in_hidden else embed_dims
        self.ffn = nn.Sequential(  # sigma
            nn.LayerNorm(width), nn.Linear(width, ffn_ratio * hidden_dims),
            nn.ReLU(inplace=True), nn.Dropout(dropout),
            nn.Linear(ffn_ratio * hidden_dims, width))
        self.cls = nn.Linear(embed_dims, cls_out_channels)  # N_cls = base classifier + this
        self.reg = (nn.Sequential(nn.Linear(embed_dims, 4)) if linear_reg else  # N_box
                    nn.Sequential(nn.Linear(embed_dims, hidden_dims), nn.ReLU(inplace=True),
                                  nn.Linear(hidden_dims, 4)))
        for last in (self.combine, self.ffn[-1], self.cls, self.reg[-1]):
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)

    def project_local(self, roi_feats: Tensor) -> Tensor:
        """L_i, (B*N, H), from what the stage reads in the neighbour frame: (B*N, C, S, S)
        RoI features, or (B*N, D) base embeddings with local_features='base_head' or
        'neighbour_embeds'. Row by row: the head may project the RoIs block by block."""
        return self.local_proj(roi_feats)

    def forward(self, embeds: Tensor, local: Tensor, base_classifier: nn.Module,
                padding: Optional[Tensor] = None):
        """embeds: (B, N, D) dE_{i-1}; local: (B*N, H) L_i (``project_local``);
        base_classifier: the base detector's last classification layer (D -> K);
        padding: (B, N) True for objects that only pad a batch (two-stage frames with fewer
        proposals): they are left out of the keys every object attends to, so they change
        nothing for the others.

        Returns dE_i (B, N, D), class logits (B, N, cls_out_channels), box deltas (B, N, 4).
        """
        b, n, _ = embeds.shape
        local = local.view(b, n, -1)  # L_i (B, N, H)
        with profiled(GLOBAL):
            glob = self.global_proj(embeds)  # G_i (B, N, H)
        with profiled(ATTENTION):
            if padding is not None:
                if not padding.any():
                    padding = None
                else:  # an image with no object at all keeps its keys (else: no softmax)
                    padding = padding & ~padding.all(1, keepdim=True)
            attended = cross_attention(self.cross_attn, local, glob, padding)
            attended = self.attn_norm(local + attended)  # M(L_i, G_i), (B, N, H)
        with profiled(SIGMA):
            if self.sigma_in_hidden:
                x = embeds + self.combine(attended + self.ffn(attended))
            else:
                x = embeds + self.combine(attended)  # G: residual combine with dE_{i-1}
                x = x + self.ffn(x)  # sigma
        with profiled(HEADS):
            # base_classifier(x) + self.cls(x) as one product (the same sum, one matmul less)
            logits = F.linear(x, base_classifier.weight + self.cls.weight,
                              base_classifier.bias + self.cls.bias)
            return x, logits, self.reg(x)
