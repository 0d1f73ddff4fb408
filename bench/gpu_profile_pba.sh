#!/usr/bin/env bash
# ON the GPU machine (call 2 of the warp carry, ../shared/gpu/README.md): the pba probe over the variants in
# $VARIANTS (gpu_probe_pba.py --variant specs, space-separated), then Nsight Compute on the base plan's warm
# launches (the row pass and the 1D-pass kernels; NCU_KERNELS, NCU_SKIP, NCU_COUNT): details page and
# per-SASS-line stall samples, into $OUT. INDICES=0 skips the feature-transform rows, PROBE=0 the probe.
set -uo pipefail
source "$(dirname "$0")/gpu_env.sh"
quiet() { grep -v '^Module \|^Warp '; }
# default: the package's kernels first (the same-machine baseline), then the candidates: 32 or 8 bands per line,
# 1 or 4 lines a block, the first pass with 8 segments a line or without the one-kernel first pass; the most
# promising first, as a time-limited run keeps only the rows it finished (the other pba/tile constants follow
# from PBA_BANDS, TILE_ROWS and COL_SEGS in kernels/distance.py). Session 16's kernels, for a baseline of the
# same call: copy them to .probe/ (git-excluded, carried) and add e.g. VARIANTS="s16=.probe/distance_s16.py ..."
B32R1=PBA_BANDS=32,TILE_ROWS=1
B16R4=PBA_BANDS=16,TILE_ROWS=4
B8=PBA_BANDS=8,TILE_ROWS=4
COL8=COL_SEGS=8,COL_WORDS=4,COL_LANES=256
DEFAULT="base=- b32r1=-:$B32R1 b16r4=-:$B16R4 col8=-:$COL8 nocol=-:plan._column_words=0 b8=-:$B8"
args=(); for v in ${VARIANTS:-$DEFAULT}; do args+=(--variant "$v"); done
[ "${PROBE:-1}" = 1 ] && timeout "${PROBE_S:-240}" python3 bench/gpu_probe_pba.py --device cuda:0 $([ "${INDICES:-1}" = 1 ] && echo --indices) "${args[@]}" 2>&1 | tee "$OUT/pba_probe.log" | quiet
[ "${NCU:-1}" = 1 ] || exit 0
NCU_BIN=$(command -v ncu || ls /opt/nvidia/nsight-compute/*/ncu 2>/dev/null | head -1)
echo "== ncu: $NCU_BIN"
timeout "${NCU_S:-200}" "$NCU_BIN" --clock-control none -k "regex:${NCU_KERNELS:-edt_(line_pba|column|chunk)}" --launch-skip "${NCU_SKIP:-3}" \
  --launch-count "${NCU_COUNT:-3}" --set full --import-source yes -f -o "$OUT/pba" \
  python3 bench/gpu_probe_pba.py --device cuda:0 --ncu --lineinfo --json /tmp/ncu_probe.json 2>&1 | quiet | tail -n 5
"$NCU_BIN" -i "$OUT/pba.ncu-rep" --page details > "$OUT/ncu_details.txt" 2>&1
"$NCU_BIN" -i "$OUT/pba.ncu-rep" --page source --csv --print-source sass -k regex:edt_line_pba > "$OUT/ncu_sass.csv" 2>&1 \
  || "$NCU_BIN" -i "$OUT/pba.ncu-rep" --page source --csv -k regex:edt_line_pba > "$OUT/ncu_sass.csv" 2>&1
grep -E "^  [a-z_]+|Duration|Registers Per|Achieved Occupancy|Theoretical Occupancy|Block Limit|Dynamic Shared|Warp Cycles Per Issued|Executed Ipc A|Local Memory" "$OUT/ncu_details.txt" | head -n 90
wc -c "$OUT"/*
