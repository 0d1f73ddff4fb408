"""``python -m bench [--device cuda] [--json OUT] [--quick] [--only skin,raster]``: every timing script, one table.

Each script exposes ``run(device, quick) -> rows`` (``bench/_common.py``); a failed or missing one is reported
and the others still run (exit status 1).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback

from . import _common

# name: module; the kernel families and the fitting iteration, then the whole frame
SCRIPTS = {"skin": "bench.bench_skin", "raster": "bench.bench_raster", "distance": "bench.bench_distance",
           "carve": "bench.bench_carve", "fit_iter": "bench.bench_fit_iter", "frame": "bench.frame"}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench")
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (default: %(default)s)")
    p.add_argument("--json", default=None, help="write all rows + metadata (device, versions, commit) to this file")
    p.add_argument("--quick", action="store_true", help="fewer repeats and sizes (smoke run)")
    p.add_argument("--only", "--families", dest="only", default=None,
                   help="comma-separated subset of: " + ",".join(SCRIPTS))
    a = p.parse_args(argv)
    names = [n for n in a.only.split(",") if n] if a.only else list(SCRIPTS)
    unknown = [n for n in names if n not in SCRIPTS]
    if unknown:
        p.error(f"--only: unknown {', '.join(unknown)} (choose from {', '.join(SCRIPTS)})")
    rows, failed = [_common.copy_bandwidth(a.device)], []
    for name in names:
        try:
            mod = importlib.import_module(SCRIPTS[name])
        except ModuleNotFoundError as exc:
            print(f"bench: {SCRIPTS[name]} unavailable: {exc}", file=sys.stderr)
            failed.append(name)
            continue
        print(f"bench: running {name} on {a.device} ...", file=sys.stderr, flush=True)
        try:
            rows.extend(mod.run(a.device, a.quick))
        except Exception:
            traceback.print_exc()
            failed.append(name)
        if a.json:  # after every family, so a run cut short keeps what finished
            _common.write_json(a.json, rows, a.device)
    _common.print_table(rows)
    if a.json:
        _common.write_json(a.json, rows, a.device)
    if failed:
        print(f"bench: failed or missing: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
