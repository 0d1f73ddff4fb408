#!/usr/bin/env bash
# ON the GPU machine (call 2 of the warp carry, ../shared/gpu/README.md): the pba probe over the variants in
# $VARIANTS (gpu_probe_pba.py --variant specs, space-separated), then Nsight Compute on the base plan's warm
# launches (the row pass and the 1D-pass kernels; NCU_KERNELS, NCU_SKIP, NCU_COUNT): details page and
# per-SASS-line stall samples, into $OUT. INDICES=0 skips the feature-transform rows, PROBE=0 the probe.
set -uo pipefail
source "$(dirname "$0")/gpu_env.sh"
quiet() { grep -v '^Module \|^Warp '; }
# default: the session-3 kernels (s3) first (the same-machine baseline), then the candidates: the one-kernel
# first pass (col, c), colouring from the band stacks (stk, s) or strided straight to global memory (t), 16 or 8
# bands per line (b16, b8); the most promising first, as a time-limited run keeps only the rows it finished
# (the other pba/tile constants follow from PBA_BANDS and TILE_ROWS in kernels/distance.py)
B16=PBA_BANDS=16,TILE_ROWS=2
B8=PBA_BANDS=8,TILE_ROWS=4
B4=PBA_BANDS=4,TILE_ROWS=8
C=plan._column_words=1
S=plan._pba_stacks=1
T=PBA_STRIDED=1,plan._pba_stacks=1
B32=PBA_BANDS=32,TILE_ROWS=2
DEFAULT="s3=- b8t=-:$B8,$T,$C b16t=-:$B16,$T,$C col=-:$C s3t=-:$B32,$T,$C b4t=-:$B4,$T,$C b16s=-:$B16,$C,$S b8s=-:$B8,$C,$S colstk=-:$C,$S b16c=-:$B16,$C b8c=-:$B8,$C"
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
