"""mmdet's DINO at any transformer width.

mmdet 3.3's ``DinoTransformerDecoder`` encodes each reference box with
``coordinate_to_encoding`` at its default of 128 sine features per coordinate (512 in all) but
sizes the MLP that reads them as ``2 * embed_dims``, so DINO only builds at embed_dims=256.
``SlimDINO`` is DINO with that MLP sized to what it is given, for CPU-sized models (e.g.
128-d on ToyVID); at 256-d it is DINO itself. Nothing else differs.
"""
from mmdet.models.detectors import DINO
from mmdet.models.layers.transformer.utils import MLP
from mmdet.registry import MODELS

SINE_FEATS = 4 * 128  # coordinate_to_encoding's output for a (cx, cy, w, h) box


@MODELS.register_module()
class SlimDINO(DINO):

    def _init_layers(self) -> None:
        super()._init_layers()
        if self.embed_dims * 2 != SINE_FEATS:
            self.decoder.ref_point_head = MLP(SINE_FEATS, self.embed_dims, self.embed_dims, 2)
