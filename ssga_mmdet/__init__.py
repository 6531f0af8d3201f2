"""SSGA-Net for MMDetection 3.x: importing this package registers its modules in mmdet's
registries (configs reach it through ``custom_imports=dict(imports=['ssga_mmdet'])``)."""
from . import compat  # noqa: F401  (first: checkpoints must load before anything else runs)
from . import datasets, engine, evaluation, models  # noqa: F401
from .stage_order import STAGE_ORDERS, stage_order
from .version import __version__

__all__ = ['__version__', 'STAGE_ORDERS', 'stage_order']
