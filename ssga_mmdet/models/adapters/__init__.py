from .base import DetectorAdapter
from .detr_family import DETRFamilyAdapter

__all__ = ['DetectorAdapter', 'DETRFamilyAdapter']
