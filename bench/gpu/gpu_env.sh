# Sourced ON the GPU machine by bench/gpu/run_gpu.sh and bench/gpu/gpu_batch.sh, from the repository root: unpack
# the carried warp (../shared/gpu/README.md, call 2), install the carried wheels (.whl/, e.g. trimesh, tqdm), link
# warpfit/kernels (the package mapping of an install, in this bare copy), set PYTHONPATH, name the card.
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
[ -d "$HOME/wsite/warp" ] || bash .w2/unpack.sh >/dev/null || exit 3
# once per machine (a script may source this file again through another one)
[ -f /tmp/site/.warpfit_wheels ] || { python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl >/dev/null 2>&1 && touch /tmp/site/.warpfit_wheels; }
[ -e warpfit/kernels ] || ln -s ../kernels warpfit/kernels
export PYTHONPATH=$HOME/wsite:/tmp/site:$PWD PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.sm --format=csv,noheader
