"""``warpfit merge OUT...``: summary.json, report.html and the motion files of output folders rebuilt from their
complete frame folders (runs or chunks of one capture written into one folder separately)."""

from __future__ import annotations

import argparse


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("merge", help="rebuild summary.json, report.html and motion files from an OUT's frame folders",
                       description="Rebuild OUT/summary.json, OUT/report.html and the motion files (motion.glb, "
                                   "motion.bvh, joints.trc, sequence.npz) of each output folder from every complete "
                                   "frame folder in it (OUT/<frame>/params.json), e.g. after several 'warpfit fit "
                                   "--frames' runs into the same --out.")
    p.add_argument("out", nargs="+", metavar="OUT", help="the --out folder of warpfit fit")
    return p


def run(args) -> int:
    from pathlib import Path

    from ..output.lock import RunLock
    from ..pipeline.distributed import merge_outputs

    for out in args.out:
        lock = RunLock()  # not while a run writes into the folder
        if Path(out).is_dir():
            lock.acquire(Path(out).resolve())
        try:
            print(f"report: {merge_outputs(out)}")
        finally:
            lock.release()
    return 0
