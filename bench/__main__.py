"""``python -m bench [--device cuda] [--json OUT] [--quick] [--only skin,raster]``: every benchmark, one table."""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback

from . import _common

SCRIPTS = ["skin", "raster", "distance", "carve", "fit_iter", "frame"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench")
    p.add_argument("--device", default="cpu")
    p.add_argument("--json", default=None, help="write all rows + metadata to this JSON file")
    p.add_argument("--quick", action="store_true", help="fewer repeats and sizes (smoke run)")
    p.add_argument("--only", default=None, help="comma-separated subset of: " + ",".join(SCRIPTS))
    a = p.parse_args(argv)
    names = a.only.split(",") if a.only else SCRIPTS
    rows, failed = [_common.copy_bandwidth(a.device)], []
    for name in names:
        try:
            mod = importlib.import_module(f"bench.bench_{name}")
        except ModuleNotFoundError as exc:
            print(f"bench: bench_{name} unavailable: {exc}", file=sys.stderr)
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
