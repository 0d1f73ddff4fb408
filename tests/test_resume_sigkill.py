"""A `warpfit fit` killed with SIGKILL mid-sequence and rerun with --resume ends identical to an uninterrupted run;
the same capture twice gives the same numbers (determinism, same device)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL is POSIX")

# the restarts and the detail layer are other tests' (they triple this test's three CPU fits at 96 px)
FIT_ARGS = ["--device", "cpu", "--no-progress", "--hull-resolution", "32", "--escape", "never", "--detail", "0"]


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    from warpfit.synth import synthesize

    root = tmp_path_factory.mktemp("walk") / "cap"
    synthesize(root, cameras=4, size=96, frames=2, seed=11, motion="walk")
    return root


def _fit(capture, out, *extra, wait=True):
    cmd = [sys.executable, "-m", "warpfit", "fit", str(capture), "--out", str(out), *FIT_ARGS, *extra]
    env = dict(os.environ, PYTHONHASHSEED="0")
    if wait:
        return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)


def _numbers(params_path: Path) -> np.ndarray:
    p = json.loads(params_path.read_text())
    return np.concatenate([np.ravel(p["shape"]), np.ravel(p["pose"]), np.ravel(p["translation"])]).astype(float)


def _frames(out: Path):
    return sorted(d.name for d in out.iterdir() if d.is_dir() and d.name.isdigit())


def test_sigkill_then_resume_equals_uninterrupted_run(capture, tmp_path):
    ref = tmp_path / "ref"
    r = _fit(capture, ref)
    assert r.returncode == 0, r.stderr

    out = tmp_path / "out"
    proc = _fit(capture, out, wait=False)
    deadline = time.time() + 600
    while not (out / "000000" / "params.json").exists():  # frame 0 complete: kill during frame 1
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.time() < deadline
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "000001" / "params.json").exists(), "the run finished before it could be killed"
    for p in out.rglob("*"):  # nothing half-written under a final name: unfinished files keep a temporary name
        if p.is_file() and p.suffix in (".ply", ".json", ".png", ".html"):
            assert p.stat().st_size > 0, p

    r = _fit(capture, out, "--resume")
    assert r.returncode == 0, r.stderr
    assert _frames(out) == _frames(ref) == ["000000", "000001"]
    for f in _frames(ref):
        np.testing.assert_allclose(_numbers(out / f / "params.json"), _numbers(ref / f / "params.json"), atol=1e-6)
        assert (out / f / "body.ply").read_bytes() == (ref / f / "body.ply").read_bytes()
    leftovers = [p for p in out.rglob("*") if ".tmp" in p.name or p.name.startswith(".")]
    assert not leftovers, leftovers
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["frames"]) == 2
