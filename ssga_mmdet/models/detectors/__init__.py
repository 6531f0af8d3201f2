from .smca_detr import SMCADETR, SMCADETRHead

__all__ = ['SMCADETR', 'SMCADETRHead']
