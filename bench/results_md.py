"""Turn suite JSON files into the tables of bench/RESULTS.md.

``python bench/results_md.py cpu.json cuda.json > table.md``: per device, each figure with its ratio to the best
peer of the same case and to the memory-bandwidth floor (a row's ``bytes`` over the measured copy bandwidth).
"""

from __future__ import annotations

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from bench import _common  # noqa: E402


def table(doc: dict) -> str:
    meta, rows = doc["metadata"], doc["results"]
    bw = next((r.get("bandwidth_gbs") for r in rows if r["name"] == "memcpy"), None)
    best = {}
    for r in rows:
        if not r["impl"].startswith("warp") and r["name"] != "memcpy":
            best[r["name"]] = min(best.get(r["name"], float("inf")), r["median_ms"])
    out = [f"### {meta.get('device_name', meta.get('device'))} ({meta.get('device')}), warp {meta.get('warp')}, "
           f"commit {meta.get('commit')}, {meta.get('time_utc')}",
           "", f"Copy bandwidth (read + write): {bw:.0f} GB/s" if bw else "", "",
           "| benchmark | impl | median ms | IQR ms | n | vs best peer | floor ms | x floor | notes |",
           "|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        ratio = ""
        if r["impl"].startswith("warp") and r["name"] in best and r["median_ms"] > 0:
            ratio = _common.peer_ratio(best[r["name"]], r["median_ms"])
        floor = xfloor = ""
        if bw and r.get("bytes") and r["impl"].startswith("warp"):
            f_ms = r["bytes"] / (bw * 1e9) * 1e3
            floor, xfloor = f"{f_ms:.4f}", f"{r['median_ms'] / f_ms:.1f}"
        out.append(f"| {r['name']} | {r['impl']} | {r['median_ms']:.4f} | {r['spread_ms']:.4f} | {r['repeats']} | "
                   f"{ratio} | {floor} | {xfloor} | {r.get('notes', '')} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    for path in (argv if argv is not None else sys.argv[1:]):
        with open(path) as f:
            print(table(json.load(f)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
