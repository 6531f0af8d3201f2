"""Import a script under tools/ as a module, so tests call its functions in-process."""
import importlib.util
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def load_tool(relative_path: str):
    """``relative_path`` from the repo root; the script's folder is importable while it loads
    (tools/test.py imports its sibling train.py)."""
    path = REPO / relative_path
    spec = importlib.util.spec_from_file_location(f'tool_{path.stem}', path)
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(path.parent))
    return module
