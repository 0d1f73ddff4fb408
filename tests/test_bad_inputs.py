"""The bad-input corpus (tests/bad_inputs/cases, made by make_corpus.py): each broken capture gives exit status 2
and one line naming what is wrong; accepted oddities (16-bit, RGBA, a blank camera, a border-cut view) give 0;
nothing is ever left half-written under --out."""

import json
import re
import shutil
from pathlib import Path

import pytest

from warpfit.cli import main

HERE = Path(__file__).resolve().parent / "bad_inputs"
CASES = json.loads((HERE / "cases.json").read_text())
TEMP_MARKERS = (".tmp", ".part", "~")


def _no_half_written(out: Path) -> None:
    if not out.is_dir():  # refused before anything was written (or --out named a file)
        return
    for p in out.rglob("*"):
        assert not any(m in p.name for m in TEMP_MARKERS), f"left behind: {p}"
    for d in out.iterdir():  # a frame folder exists only complete (params.json is written last)
        if d.is_dir() and re.fullmatch(r"\d{6}", d.name) and any(d.iterdir()):
            assert (d / "params.json").exists() or (d / "visual_hull.ply").exists(), f"half-written frame {d}"


def test_corpus_is_large_enough():
    assert sum(1 for c in CASES.values() if c["exit"] == 2) >= 30


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_case(name, tmp_path, capsys):
    spec = CASES[name]
    case = tmp_path / name
    shutil.copytree(HERE / "cases" / name, case)  # never write into the committed corpus
    out = case / spec["out"] if "out" in spec else tmp_path / "out"
    argv = [spec["command"], str(case), "--out", "" if spec.get("out") == "" else str(out), "--device", "cpu"]
    argv += spec.get("args", [])
    argv += ["--resolution", "24"] if spec["command"] == "hull" else ["--no-progress"]
    status = main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("warpfit: error:")]
    if spec["exit"] == 2:
        assert status == 2, err
        assert len(lines) == 1, err
        assert re.search(spec["expect"], lines[0]), f"{lines[0]!r} does not match {spec['expect']!r}"
    else:
        assert status == spec["exit"], err
        assert not lines, err
    _no_half_written(out)
