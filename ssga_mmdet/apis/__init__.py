"""Inference APIs: ``OnlineVideoDetector`` detects a stream of frames one at a time."""
from .online_detector import OnlineVideoDetector, stream_pipeline

__all__ = ['OnlineVideoDetector', 'stream_pipeline']
