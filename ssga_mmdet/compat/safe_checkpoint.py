"""Let mmengine's own checkpoints load under torch >= 2.6, where ``torch.load`` defaults to
``weights_only=True``.

mmengine 0.10.7 pickles numpy arrays and scalars (``meta``) and its ``HistoryBuffer`` log
buffers (``message_hub``) into every Runner checkpoint, so ``--resume`` and ``load_from`` fail
with "Weights only load failed". Rather than turning ``weights_only`` off (which lets a crafted
file run code), exactly the types mmengine writes are allow-listed.

One of them needs care: ``HistoryBuffer``'s statistic methods are pickled as
``getattr(HistoryBuffer, 'min')``. Allow-listing ``builtins.getattr`` itself would reach any
attribute of any allow-listed object, so the name ``getattr`` is bound to
``restricted_getattr``, which resolves only those four methods of ``HistoryBuffer``.
"""
import codecs

import numpy as np
import torch
from mmengine.logging import HistoryBuffer

HISTORY_BUFFER_STATISTICS = ('min', 'max', 'mean', 'current')


def restricted_getattr(obj, name, *default):
    """``getattr`` as a checkpoint may call it: ``HistoryBuffer``'s statistic methods only."""
    if obj is HistoryBuffer and name in HISTORY_BUFFER_STATISTICS and not default:
        return getattr(HistoryBuffer, name)
    raise torch.serialization.pickle.UnpicklingError(
        f'checkpoint asks for getattr({obj!r}, {name!r}); only HistoryBuffer statistic methods '
        f'{HISTORY_BUFFER_STATISTICS} are allowed in a weights-only load')


def _numpy_types():
    multiarray = np._core.multiarray if hasattr(np, '_core') else np.core.multiarray
    dtype_classes = [type(np.dtype(t)) for t in np.sctypeDict.values()]
    return [np.ndarray, np.dtype, multiarray._reconstruct, multiarray.scalar,
            *dict.fromkeys(dtype_classes)]


def allow_mmengine_checkpoints() -> None:
    """Allow-list, process-wide, the types mmengine writes into its checkpoints."""
    if not hasattr(torch.serialization, 'add_safe_globals'):  # torch < 2.4 loads them anyway
        return
    torch.serialization.add_safe_globals([
        HistoryBuffer,
        codecs.encode,  # how numpy's pickles carry raw bytes
        *_numpy_types(),
        # Both spellings: protocol-2 pickles name the builtins module '__builtin__'.
        (restricted_getattr, 'builtins.getattr'),
        (restricted_getattr, '__builtin__.getattr'),
    ])
