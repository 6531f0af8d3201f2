"""SSGA-Net for MMDetection 3.x: importing this package registers its modules in mmdet's
registries (configs reach it through ``custom_imports=dict(imports=['ssga_mmdet'])``)."""
from . import compat  # noqa: F401  (first: checkpoints must load before anything else runs)
from .version import __version__

__all__ = ['__version__']
