from .base import DetectorAdapter
from .detr_family import DETRFamilyAdapter
from .two_stage import TwoStageAdapter

__all__ = ['DetectorAdapter', 'DETRFamilyAdapter', 'TwoStageAdapter']
