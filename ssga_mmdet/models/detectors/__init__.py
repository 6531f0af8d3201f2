from .slim_dino import SlimDINO
from .smca_detr import SMCADETR, SMCADETRHead

__all__ = ['SlimDINO', 'SMCADETR', 'SMCADETRHead']
