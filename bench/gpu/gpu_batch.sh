#!/usr/bin/env bash
# ON the GPU machine, from the repository root: one JSON per bench family in $OUT, most important first, each
# under its own time limit, so a call cut short still brings back what finished.
#   usage: bash bench/gpu/gpu_batch.sh fam:seconds ...   (fam: a name of python -m bench --only)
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
import importlib, bench._common as c
from bench.__main__ import SCRIPTS
rows = importlib.import_module(SCRIPTS['$fam']).run('cuda:0', False)
c.print_table(rows)
c.write_json('$OUT/$fam.json', rows, 'cuda:0')" 2>&1 | grep -v "^Module\|^Warp" | tail -14
done
