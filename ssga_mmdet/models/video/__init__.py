"""What every online video method here shares: the per-video frame memory, the frame objects
exchanged with a base detector, the family adapters that read mmdet detectors, and the mapping
of plain mmdet checkpoints into a wrapper."""
from .adapters import DETRFamilyAdapter, DetectorAdapter, TwoStageAdapter, build_adapter
from .frame_memory import FrameMemory
from .frame_objects import FrameObjects, NeighbourFrame
from .roi_sampler import GatherRoIExtractor

__all__ = ['DETRFamilyAdapter', 'DetectorAdapter', 'FrameMemory', 'FrameObjects',
           'GatherRoIExtractor', 'NeighbourFrame', 'TwoStageAdapter', 'build_adapter']
