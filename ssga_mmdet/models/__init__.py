from .frame_memory import FrameMemory
from .frame_objects import FrameObjects, NeighbourFrame
from .ssga_video_detector import SSGAVideoDetector, build_adapter
from .stepwise_gla_head import StepwiseGLAHead

__all__ = ['FrameMemory', 'FrameObjects', 'NeighbourFrame', 'SSGAVideoDetector',
           'StepwiseGLAHead', 'build_adapter']
