#!/usr/bin/env bash
# ON the GPU machine: one JSON per bench family in $OUT, most important first, each under its own time limit,
# so a call cut short still brings back what finished. usage: bash bench/gpu_batch.sh fam:seconds ...
set -uo pipefail
source "$(dirname "$0")/gpu_env.sh"
python3 -c "
import json, bench._common as c
json.dump({'metadata': c.metadata('cuda:0'), 'results': [c.copy_bandwidth('cuda:0')]}, open('$OUT/memcpy.json', 'w'))
print('memcpy', json.load(open('$OUT/memcpy.json'))['results'][0]['notes'])"
for spec in "$@"; do
  fam=${spec%%:*}; secs=${spec##*:}
  echo "== $fam (limit ${secs}s)"
  timeout "$secs" python3 -c "
import sys, bench._common as c, importlib
m = importlib.import_module('bench.bench_$fam')
rows = m.run('cuda:0', False)
c.print_table(rows)
c.write_json('$OUT/$fam.json', rows, 'cuda:0')" 2>&1 | grep -v "^Module\|^Warp" | tail -14
done
