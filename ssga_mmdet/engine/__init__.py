from .dynamic_stop_hook import DynamicStopHook
from .video_visualization_hook import VideoDetVisualizationHook

__all__ = ['DynamicStopHook', 'VideoDetVisualizationHook']
