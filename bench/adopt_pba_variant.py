"""Make the fastest exact variant of a pba probe run (``bench/gpu_probe_pba.py``'s JSON) the build default:
rewrite its ``NAME = wp.constant(...)`` lines in ``kernels/distance.py`` and its plan switches
(``plan._column_words`` -> ``COLUMN_WORDS``) in
``warpfit/ops/distance.py``, in place. Run on the GPU machine's copy after the probe, so the CUDA tests and
``python -m bench --only distance`` of the same call run the winner; run here with the JSON that came back to
make the same edit in the repository.

The winner: among the variants exact on every case, the smallest ``graph_ms`` on the ``blob`` case without
indices (ties: the first in the run's order). ``--variant LABEL`` adopts a named one instead; ``--dry-run``
only prints the choice and the edits.

    python3 bench/adopt_pba_variant.py $OUT/pba_probe.json
    python3 bench/adopt_pba_variant.py bench/results/<run>/pba_probe.json --variant b8t --dry-run
"""

from __future__ import annotations

import argparse
import json
import os
import sys

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

from bench.gpu_probe_pba import rewrite_lines  # noqa: E402  (the probe's own constant rewrite)
KERNELS = os.path.join(_ROOT, "kernels", "distance.py")
HOST = os.path.join(_ROOT, "warpfit", "ops", "distance.py")
# plan attribute -> the host module switch that sets it by default
PLAN_SWITCHES = {"_column_words": "COLUMN_WORDS"}


def choose(rows: list[dict], label: str | None = None) -> dict:
    """The row (blob, no indices) of the variant to adopt; raises ValueError if there is none."""
    exact: dict[str, bool] = {}
    for r in rows:
        exact[r["variant"]] = exact.get(r["variant"], True) and bool(r.get("exact"))
    cands = [r for r in rows if r.get("case") == "blob" and not r.get("indices") and "graph_ms" in r]
    if label is not None:
        cands = [r for r in cands if r["variant"] == label]
        if not cands:
            raise ValueError(f"no timed blob row for variant '{label}'")
        if not exact[label]:
            raise ValueError(f"variant '{label}' is not exact on every case")
        return cands[0]
    cands = [r for r in cands if exact[r["variant"]] and r.get("path", "-") == "-"]
    if not cands:
        raise ValueError("no exact, timed variant of the package's kernels in this run")
    return min(cands, key=lambda r: r["graph_ms"])  # min keeps the first of equals


def edits(constants: dict) -> tuple[dict, dict]:
    """Split a variant's overrides into kernel constants {NAME: value} and host switches {NAME: bool}."""
    kern, host = {}, {}
    for k, v in constants.items():
        if k.startswith("plan."):
            attr = k[5:]
            if attr not in PLAN_SWITCHES:
                raise ValueError(f"plan attribute '{attr}' has no host switch to set")
            host[PLAN_SWITCHES[attr]] = bool(int(v))
        else:
            kern[k] = v
    return kern, host


def adopt(row: dict, dry_run: bool = False, kernels: str = KERNELS, host_path: str = HOST) -> list[str]:
    """Apply ``row``'s constants and switches to the two source files; returns a line per edit."""
    kern, host = edits(row.get("constants", {}))
    lines = [f"{n} = {v}  (kernels/distance.py)" for n, v in kern.items()]
    lines += [f"{n} = {v}  (warpfit/ops/distance.py)" for n, v in host.items()]
    ksrc = rewrite_lines(open(kernels).read(), kern, where="kernels/distance.py")
    hsrc = rewrite_lines(open(host_path).read(), host, r"^{name} = (True|False)(?P<c>\s*#.*)?$", "{name} = {value}",
                         where="warpfit/ops/distance.py")
    if not dry_run:
        for path, src in ((kernels, ksrc), (host_path, hsrc)):
            tmp = path + ".tmp"
            with open(tmp, "w") as f:
                f.write(src)
            os.replace(tmp, path)
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("probe_json")
    ap.add_argument("--variant", default=None, help="adopt this label instead of the fastest exact one")
    ap.add_argument("--dry-run", action="store_true")
    a = ap.parse_args(argv)
    with open(a.probe_json) as f:
        rows = json.load(f)["rows"]
    try:
        row = choose(rows, a.variant)
        lines = adopt(row, a.dry_run)
    except ValueError as exc:
        print(f"adopt_pba_variant: {exc}", file=sys.stderr)
        return 2
    print(f"adopt {row['variant']}: {row['graph_ms']} ms (blob, graph replay)" + (" [dry run]" if a.dry_run else ""))
    for line in lines or ["(the package defaults already)"]:
        print("  " + line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
