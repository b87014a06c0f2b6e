#!/usr/bin/env bash
# Set up genfilter in ./.venv (idempotent): a virtual environment, PyTorch's CPU build where no torch
# is installed yet, then the package itself. `bash setup.sh --dev` adds the test and lint tools (pytest, ruff),
# `bash setup.sh --dask` the Dask executor, `--netcdf` xarray for NetCDF files, `--docs` the documentation
# tools (mkdocs; --dev includes all three). Override the interpreter with PYTHON=..., the torch requirement with
# TORCH_SPEC=... (default: the CPU wheel torch==2.13.0; any torch>=2.2 works). TORCH_SPEC is split into words,
# so it can carry pip options too: TORCH_SPEC="torch --index-url URL" (a CUDA wheel index of your choice).
set -euo pipefail
cd "$(dirname "$0")"
PYTHON="${PYTHON:-python3}"
TORCH_SPEC="${TORCH_SPEC:-torch==2.13.0}"
read -r -a TORCH_ARGS <<< "$TORCH_SPEC"  # several words: a requirement and pip options
extras=""
for arg in "$@"; do
  case "$arg" in
    --dev) extras="${extras:+$extras,}dev" ;;
    --dask) extras="${extras:+$extras,}dask" ;;
    --netcdf) extras="${extras:+$extras,}netcdf" ;;
    --docs) extras="${extras:+$extras,}docs" ;;
    *) echo "setup.sh: unknown option $arg (use --dev, --dask, --netcdf, --docs)" >&2; exit 2 ;;
  esac
done
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
PIP=(.venv/bin/python -m pip -q --disable-pip-version-check)
# install torch first, so that the torch>=2.2 requirement below is already met and pip does not
# pull a multi-GB CUDA build on a machine without a GPU
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
  echo "setup.sh: installing PyTorch ($TORCH_SPEC)" >&2
  "${PIP[@]}" install "${TORCH_ARGS[@]}"
fi
echo "setup.sh: installing genfilter${extras:+[$extras]}" >&2
"${PIP[@]}" install -e ".${extras:+[$extras]}"
