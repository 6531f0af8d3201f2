from .detectors import SMCADETR, SMCADETRHead
from .frame_memory import FrameMemory
from .frame_objects import FrameObjects, NeighbourFrame
from .layers import SMCATransformerDecoder, SMCATransformerDecoderLayer
from .ssga_video_detector import SSGAVideoDetector, build_adapter
from .stepwise_gla_head import StepwiseGLAHead

__all__ = ['FrameMemory', 'FrameObjects', 'NeighbourFrame', 'SMCADETR', 'SMCADETRHead',
           'SMCATransformerDecoder', 'SMCATransformerDecoderLayer', 'SSGAVideoDetector',
           'StepwiseGLAHead', 'build_adapter']
