"""SMCA-DETR (Gao et al., "Fast Convergence of DETR with Spatially Modulated Co-Attention",
ICCV 2021) on mmdet 3.x's ``DETR``: single-scale (DETR's encoder on one feature map; the
paper's multi-scale encoder and scale selection are not built), spatially modulated decoder
cross-attention (``ssga_mmdet.models.layers.smca_layers``) and boxes predicted relative to the
queries' centres.

It keeps ``DetectionTransformer``'s contract: ``forward_transformer`` returns
``hidden_states`` (num_layers, B, Q, D) and ``references`` (num_layers, B, Q, 2), and the head's
``forward(hidden_states, references)`` takes exactly those names, so code that drives DETR-family
detectors through ``forward_transformer`` + ``bbox_head`` (the SSGA DETR-family adapter) needs no
SMCA branch.
"""
import copy
from typing import Dict, Tuple

import torch
from mmdet.models.dense_heads import ConditionalDETRHead
from mmdet.models.detectors import DETR
from mmdet.models.layers import DetrTransformerEncoder, SinePositionalEncoding, inverse_sigmoid
from mmdet.registry import MODELS
from mmdet.structures import OptSampleList, SampleList
from mmdet.utils import ConfigType, InstanceList
from torch import Tensor, nn

from ..layers.smca_layers import SMCATransformerDecoder, feature_coords


@MODELS.register_module()
class SMCADETR(DETR):
    """DETR with spatially modulated co-attention in the decoder (single scale).

    Config as mmdet's ``DETR``; the decoder's ``layer_cfg`` also takes ``beta`` and
    ``init_scale`` (``SMCATransformerDecoderLayer``). Use with ``SMCADETRHead``.
    """

    def _init_layers(self) -> None:
        self.positional_encoding = SinePositionalEncoding(**self.positional_encoding)
        self.encoder = DetrTransformerEncoder(**self.encoder)
        self.decoder = SMCATransformerDecoder(**self.decoder)
        self.embed_dims = self.encoder.embed_dims
        self.query_embedding = nn.Embedding(self.num_queries, self.embed_dims)
        num_feats = self.positional_encoding.num_feats
        assert num_feats * 2 == self.embed_dims, (
            f'embed_dims should be exactly 2 times of num_feats. Found {self.embed_dims} '
            f'and {num_feats}.')

    def init_weights(self) -> None:
        super().init_weights()  # xavier over every decoder matrix, SMCA predictors included
        self.decoder.reset_spatial_prior()

    def pre_transformer(self, img_feats: Tuple[Tensor],
                        batch_data_samples: OptSampleList = None) -> Tuple[Dict, Dict]:
        """DETR's, plus ``memory_coords`` (B, H*W, 2): the normalised coordinates of the
        memory's cells that the co-attention's weight maps are evaluated at."""
        encoder_inputs, decoder_inputs = super().pre_transformer(img_feats, batch_data_samples)
        batch_size, _, height, width = img_feats[-1].shape
        decoder_inputs['memory_coords'] = feature_coords(
            batch_size, height, width, decoder_inputs['memory_mask'],
            device=img_feats[-1].device)
        return encoder_inputs, decoder_inputs

    def forward_decoder(self, query: Tensor, query_pos: Tensor, memory: Tensor,
                        memory_mask: Tensor, memory_pos: Tensor,
                        memory_coords: Tensor) -> Dict:
        """Returns ``hidden_states`` (num_layers, B, Q, D) and ``references`` (num_layers, B,
        Q, 2): each layer's normalised query centres, the reference of its boxes."""
        hidden_states, references = self.decoder(
            query=query, key=memory, value=memory, query_pos=query_pos, key_pos=memory_pos,
            key_padding_mask=memory_mask, key_coords=memory_coords)
        return dict(hidden_states=hidden_states, references=references)


@MODELS.register_module()
class SMCADETRHead(ConditionalDETRHead):
    """DETR's head with boxes relative to the query centres:
    ``box = sigmoid(reg + [inverse_sigmoid(centre), 0, 0])``, layer by layer.

    ``references`` are (num_layers, B, Q, 2), one set per layer of ``hidden_states`` (the
    decoder's output), or (B, Q, 2) shared by every layer (as Conditional DETR's).

    Both of DETR's classification losses work: sigmoid focal loss (as Conditional DETR's head)
    and DETR's softmax cross-entropy with ``bg_cls_weight`` (which mmdet's ``DETRHead`` turns
    into class weights only for itself, not for subclasses; done here the same way)."""

    def __init__(self, num_classes: int, *args,
                 loss_cls: ConfigType = dict(
                     type='CrossEntropyLoss', bg_cls_weight=0.1, use_sigmoid=False,
                     loss_weight=1.0, class_weight=1.0),
                 **kwargs) -> None:
        loss_cls = copy.deepcopy(dict(loss_cls))
        bg_cls_weight = None
        class_weight = loss_cls.get('class_weight', None)
        if class_weight is not None and not loss_cls.get('use_sigmoid', False):
            if not isinstance(class_weight, float):
                raise TypeError(f'class_weight must be a float, got {type(class_weight)}')
            bg_cls_weight = float(loss_cls.pop('bg_cls_weight', class_weight))
            weights = torch.full((num_classes + 1, ), class_weight)
            weights[num_classes] = bg_cls_weight  # background is the last class
            loss_cls['class_weight'] = weights
        super().__init__(num_classes, *args, loss_cls=loss_cls, **kwargs)
        if bg_cls_weight is not None:
            self.bg_cls_weight = bg_cls_weight

    def forward(self, hidden_states: Tensor, references: Tensor) -> Tuple[Tensor, Tensor]:
        if references.dim() == 3:
            references = references[None].expand(hidden_states.shape[0], -1, -1, -1)
        if references.shape[0] != hidden_states.shape[0]:
            raise ValueError(f'{references.shape[0]} layers of references for '
                             f'{hidden_states.shape[0]} layers of hidden states')
        reg = self.fc_reg(self.activate(self.reg_ffn(hidden_states)))
        offset = torch.cat([inverse_sigmoid(references), reg.new_zeros(reg.shape[:-1] + (2, ))],
                           -1)
        layers_bbox_preds = (reg + offset).sigmoid()
        layers_cls_scores = self.fc_cls(hidden_states)
        return layers_cls_scores, layers_bbox_preds

    def predict(self, hidden_states: Tensor, references: Tensor,
                batch_data_samples: SampleList, rescale: bool = True) -> InstanceList:
        """From the last decoder layer only, with its own references."""
        batch_img_metas = [s.metainfo for s in batch_data_samples]
        last_refs = references[-1:] if references.dim() == 4 else references
        outs = self(hidden_states[-1:], last_refs)
        return self.predict_by_feat(*outs, batch_img_metas=batch_img_metas, rescale=rescale)
