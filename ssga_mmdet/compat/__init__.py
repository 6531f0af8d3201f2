from .safe_checkpoint import (HISTORY_BUFFER_STATISTICS, allow_mmengine_checkpoints,
                              restricted_getattr)

allow_mmengine_checkpoints()

__all__ = ['HISTORY_BUFFER_STATISTICS', 'allow_mmengine_checkpoints', 'restricted_getattr']
