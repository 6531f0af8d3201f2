from .smca_layers import (SMCATransformerDecoder, SMCATransformerDecoderLayer, feature_coords,
                          smca_log_weight_map)

__all__ = ['SMCATransformerDecoder', 'SMCATransformerDecoderLayer', 'feature_coords',
           'smca_log_weight_map']
