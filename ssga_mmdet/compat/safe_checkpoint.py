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
import re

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


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be read (truncated, corrupt) or is refused (it pickles an
    object outside the weights-only allow-list); the message names the file."""


def check_checkpoint(path: str) -> None:
    """Read the local checkpoint ``path`` as mmengine will (``weights_only``, with the
    allow-list above) and raise ``CheckpointError`` naming the file if that fails.

    Torch's own messages name no file, and for a refused object suggest
    ``weights_only=False``, which would run whatever the file carries. The file is read with
    ``mmap`` where it is torch's zip format, so tensors are not copied into memory.
    """
    allow_mmengine_checkpoints()
    try:
        try:
            torch.load(path, map_location='cpu', weights_only=True, mmap=True)
        except RuntimeError as error:
            if 'mmap' not in str(error):
                raise
            torch.load(path, map_location='cpu', weights_only=True)  # legacy format
    except torch.serialization.pickle.UnpicklingError as error:
        text = str(error)
        found = re.search(r'Unsupported global: GLOBAL (\S+)', text)
        what = (f'it pickles {found.group(1)}' if found else
                text.strip().splitlines()[-1] if text.strip() else type(error).__name__)
        raise CheckpointError(
            f'{path}: refused: {what}, which a weights-only load does not allow (tensors, '
            'numpy arrays, plain containers and mmengine\'s log buffers are allowed). Only '
            'if you trust the file, re-save its state_dict with torch.load(..., '
            'weights_only=False) and torch.save'
            + (' (or the file is truncated)' if found and found.group(1).startswith('torch.')
               else '')) from None
    except (RuntimeError, EOFError, OSError, ValueError) as error:
        first = (str(error).strip().splitlines()[0] if str(error).strip()
                 else 'unexpected end of file')
        raise CheckpointError(f'{path}: cannot read the checkpoint (truncated or corrupt?): '
                              f'{type(error).__name__}: {first}') from None
