"""Models, one folder a method: ``ssga/`` (SSGA-Net), ``selsa/`` (SELSA, a peer),
``rescoring/`` (online box rescoring, a model-free peer), and ``video/`` for what the methods
share (frame memory, frame objects, family adapters); ``detectors/`` and ``layers/`` hold
SMCA-DETR, a base detector mmdet does not ship."""
from .detectors import SMCADETR, SMCADETRHead
from .layers import SMCATransformerDecoder, SMCATransformerDecoderLayer
from .rescoring import OnlineBoxRescoring, SingleFrameVideoDetector
from .selsa import SELSAAggregator, SELSAHead, SELSAVideoDetector
from .ssga import SSGAVideoDetector, StepwiseGLAHead
from .video import (FrameMemory, FrameObjects, GatherRoIExtractor, NeighbourFrame,
                    build_adapter)

__all__ = ['FrameMemory', 'FrameObjects', 'GatherRoIExtractor', 'NeighbourFrame', 'SMCADETR',
           'SMCADETRHead', 'SMCATransformerDecoder', 'SMCATransformerDecoderLayer',
           'SSGAVideoDetector', 'StepwiseGLAHead', 'build_adapter', 'OnlineBoxRescoring',
           'SingleFrameVideoDetector', 'SELSAAggregator', 'SELSAHead', 'SELSAVideoDetector']
