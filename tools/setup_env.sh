#!/usr/bin/env bash
# Creates (or tops up) the project virtualenv at .venv with torch, mmcv (with its C++ ops),
# mmengine, mmdet and this plugin in editable mode. Idempotent: a second run only checks.
#
# mmcv 2.1.0 (the newest mmdet 3.3.0 accepts) has no wheel for current torch, so it is built
# from its sdist once (~10 minutes on 2 cores) and the wheel is cached outside the repo in
# $SSGA_CACHE (default ~/.cache/ssga_mmdet), keyed by python, torch and CUDA versions.
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
venv=${VENV:-$repo/.venv}
cache=${SSGA_CACHE:-$HOME/.cache/ssga_mmdet}
python=${PYTHON:-python3}
torch_spec=${TORCH_SPEC:-torch==2.13.0}
stamp=$venv/.ssga_env_ok

log() { printf '[setup_env] %s\n' "$*"; }

# Fast path: nothing changed since the last successful set-up.
if [ -f "$stamp" ] && [ "$stamp" -nt "$repo/setup.py" ] && [ "$stamp" -nt "$0" ]; then
    exit 0
fi

if [ ! -x "$venv/bin/python" ]; then
    # A CUDA torch already installed in the base interpreter (GPU machines) is kept and
    # seen through --system-site-packages rather than replaced by a CPU/other build.
    if "$python" -c 'import torch, sys; sys.exit(0 if torch.version.cuda else 1)' 2>/dev/null; then
        log "reusing the base interpreter's CUDA torch"
        "$python" -m venv --system-site-packages "$venv"
    else
        "$python" -m venv "$venv"
    fi
fi
py=$venv/bin/python
pip() { "$py" -m pip --disable-pip-version-check "$@"; }

if ! "$py" -c 'import torch' 2>/dev/null; then
    log "installing $torch_spec"
    pip install -q "$torch_spec"
fi
pip install -q wheel ninja 'numpy<2.5' 'opencv-python-headless<5'

key=$("$py" -c 'import sys, torch; print("py%d%d-torch%s-%s" % (sys.version_info[0], sys.version_info[1], torch.__version__.split("+")[0], "cu" + torch.version.cuda.replace(".", "") if torch.version.cuda else "cpu"))')
wheels=$cache/mmcv-2.1.0-$key
if ! "$py" -c 'import mmcv, mmcv.ops; assert mmcv.__version__ == "2.1.0"' 2>/dev/null; then
    if ! ls "$wheels"/mmcv-2.1.0-*.whl >/dev/null 2>&1; then
        log "building mmcv 2.1.0 with ops for $key (about 10 minutes on 2 cores)"
        export MMCV_WITH_OPS=1 MAX_JOBS=${MAX_JOBS:-$(nproc)}
        if command -v nvcc >/dev/null && "$py" -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)'; then
            export FORCE_CUDA=1
        fi
        # mmcv's setup.py needs an old setuptools (pkg_resources and its build API); the
        # runtime one is restored below.
        pip install -q 'setuptools<70'
        tmp=$(mktemp -d)
        pip wheel -q --no-deps --no-build-isolation --no-binary mmcv -w "$tmp" mmcv==2.1.0
        mkdir -p "$wheels" && mv "$tmp"/mmcv-2.1.0-*.whl "$wheels"/ && rm -rf "$tmp"
    else
        log "using cached mmcv wheel from $wheels"
    fi
    pip install -q --no-deps "$wheels"/mmcv-2.1.0-*.whl
fi

# mmengine's wheel asks for the GUI opencv-python (needs libGL, absent on servers): install
# mmengine without dependencies, then its requirements with the headless build instead.
if ! "$py" -c 'import mmengine; assert mmengine.__version__ == "0.10.7"' 2>/dev/null; then
    pip install -q --no-deps mmengine==0.10.7
fi
# torch asks for setuptools >= 77.0.3; mmengine still imports pkg_resources (gone after 80).
pip install -q 'setuptools>=77.0.3,<81'
pip install -q -e "$repo[tests]"
if pip show -q opencv-python 2>/dev/null; then
    pip uninstall -q -y opencv-python
    pip install -q --force-reinstall --no-deps 'opencv-python-headless<5'
fi

"$py" - <<'PY'
import cv2, mmcv, mmcv.ops, mmdet, mmengine, torch, ssga_mmdet  # noqa: F401
print(f'[setup_env] ok: torch {torch.__version__}, mmcv {mmcv.__version__}, '
      f'mmengine {mmengine.__version__}, mmdet {mmdet.__version__}, cv2 {cv2.__version__}')
PY
touch "$stamp"
