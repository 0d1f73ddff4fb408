"""The fit command, the real pipeline on tiny captures, and the restarts out of a wrong basin."""

import json
import types

import numpy as np
import pytest
import warpfit
import warpfit.fitting.optimize as OPT
import warpfit.fitting.skeleton_ik as IK
import warpfit.pipeline.first_frame as FF
from warpfit import fileio as outputs
from warpfit.errors import InputError
from warpfit.pipeline.timer import FIRST_FRAME_STAGES

from pipeline_standins import (  # noqa: F401  (fixtures)
    FAST,
    _defaults,
    _optimizer_preferring_rested_arms,
    cap_dir,
    standin,
    synth_cap,
)

# the escape step's restarts of a round (warpfit.fitting.escape.escape_starts with an IK)
RESTARTS = {"arms", "left-arm", "right-arm", "yaw-", "yaw+", "left-swing-", "left-swing+", "right-swing-",
            "right-swing+", "legs"}

# --- CLI -----------------------------------------------------------------------------------------------------

def test_cli_fit_writes_report(standin, cap_dir, tmp_path, capsys, monkeypatch):
    from warpfit.cli import main

    _defaults(monkeypatch, evaluate=False)

    out = tmp_path / "cli"
    rc = main(["fit", str(cap_dir), "--out", str(out), "--frames", "0:2", "--device", "cpu", "--no-progress",
               "--hull-resolution", "64"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "report:" in text and str(out / "report.html") in text
    assert (out / "report.html").is_file() and (out / "000001" / "params.json").is_file()
    rc = main(["fit", str(cap_dir), "--out", str(out), "--frames", "0:2", "--device", "cpu", "--no-progress",
               "--resume"])
    assert rc == 0 and "(resumed)" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [
    ["fit", "{cap}", "--out", "{cap}/masks/out"],
    ["fit", "{tmp}/missing", "--out", "{tmp}/o"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--frames", "x:y"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--cameras", "camXX"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--device", "tpu"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--escape-iou", "1.5"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--shape-frames", "-1"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--shape-from", "{tmp}/missing.json"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--shape-from", "{cap}/cameras.json"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--shape-from", "{cap}"],
])
def test_cli_bad_input_exits_2_with_one_line(cap_dir, tmp_path, capsys, argv):
    from warpfit.cli import main

    argv = [a.format(cap=cap_dir, tmp=tmp_path) for a in argv]
    assert main(argv + ["--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("warpfit: error:") and "\n" not in err
    assert not (cap_dir / "masks" / "out").exists()


@pytest.mark.parametrize("argv, expected", [
    ([], {}),
    (["--escape", "never"], {"escape": False}),
    (["--escape", "always", "--escape-iou", "0.9"], {"escape": True, "escape_iou": 0.9}),
    (["--escape", "auto"], {"escape": "auto"}),
    (["--shape-frames", "0"], {"shape_frames": 0}),
    (["--shape-frames", "12", "--escape", "never"], {"shape_frames": 12, "escape": False}),
    (["--shape-frames", "6", "--shape-stride", "3"], {"shape_frames": 6, "shape_stride": 3}),
])
def test_cli_fit_passes_the_escape_and_window_options(tmp_path, monkeypatch, capsys, argv, expected):
    import warpfit.pipeline as P
    from warpfit.cli import main

    seen = {}
    monkeypatch.setattr(P, "fit", lambda *a, **kw: seen.update(kw) or [])
    assert main(["fit", str(tmp_path), "--out", str(tmp_path / "o"), "--no-progress"] + argv) == 0
    assert {k: seen[k] for k in ("escape", "escape_iou", "shape_frames", "shape_stride") if k in seen} == expected


def test_cli_fit_shape_from_passes_the_path(tmp_path, monkeypatch):
    import warpfit.pipeline as P
    from warpfit.cli import main

    seen = {}
    monkeypatch.setattr(P, "fit", lambda *a, **kw: seen.update(kw) or [])
    assert main(["fit", str(tmp_path), "--out", str(tmp_path / "o"), "--no-progress",
                 "--shape-from", str(tmp_path / "x.json")]) == 0
    assert seen["shape"] == str(tmp_path / "x.json")


def test_shape_from_a_summary_params_file_or_folder(standin, cap_dir, tmp_path):
    """option shape as a path: an earlier fit's summary.json, a frame's params.json or its output folder, read
    once the model is loaded; a file naming another body model is refused."""
    first = tmp_path / "first"
    warpfit.fit(cap_dir, "0:2", device="cpu", out=first, progress=False, **FAST)
    summary = json.loads((first / "summary.json").read_text())
    model = warpfit.BodyModel.load()
    assert summary["model"] == model.fingerprint and len(model.fingerprint) == 16
    p1 = json.loads((first / "000001" / "params.json").read_text())
    assert p1["model"] == model.fingerprint
    for src, want in ((first, summary["shape"]), (first / "summary.json", summary["shape"]),
                      (str(first / "000001" / "params.json"), p1["shape"])):
        r = warpfit.fit(cap_dir, "0", device="cpu", progress=False, shape=src, **FAST)[0]
        np.testing.assert_array_equal(r.shape, want)
    other = dict(summary, model="0123456789abcdef")
    (tmp_path / "other.json").write_text(json.dumps(other))
    with pytest.raises(InputError, match="other.json: its shape was fitted with body model 0123456789abcdef"):
        warpfit.fit(cap_dir, "0", device="cpu", progress=False, shape=tmp_path / "other.json", **FAST)
    del other["model"]  # a file from before the fingerprint: taken as it is
    (tmp_path / "old.json").write_text(json.dumps(other))
    r = warpfit.fit(cap_dir, "0", device="cpu", progress=False, shape=tmp_path / "old.json", **FAST)[0]
    np.testing.assert_array_equal(r.shape, summary["shape"])


@pytest.mark.parametrize("text, match", [
    ('{"mode": "independent", "shape": null}', "an --independent fit has no sequence shape"),
    ('{"frames": []}', 'no "shape" list'),
    ('[1, 2]', 'no "shape" list'),
    ("{not json", "not a JSON file"),
    ('{"shape": [1, "x"]}', "expects a list of shape coefficients"),
])
def test_read_shape_names_the_file_and_the_problem(tmp_path, text, match):
    f = tmp_path / "summary.json"
    f.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        outputs.read_shape(f)
    assert str(f) in str(info.value)


def test_fit_table_shows_the_final_eq5_when_a_restart_was_not_kept(capsys):
    from warpfit.commands.fit import print_table

    r = types.SimpleNamespace(frame=0, metrics={
        "iou": {"cam00": 0.9}, "mean_iou": 0.9, "total_s": 1.0, "ground_truth": None,
        "objective": {"shape": {"eq5": 0.01}, "refine": {"eq5": 0.004},
                      "escape": {"kept": False, "eq5": None, "eq5_before": 0.004}}})
    print_table([r])
    row = capsys.readouterr().out.splitlines()[1].split()
    assert row[3] == "0.004"  # the refinement's, not the escape record's None (nan)


# --- the real pipeline ---------------------------------------------------------------------------------------

def test_real_pipeline_tiny_capture(tmp_path):
    """Every real stage (hull, skeleton, IK, shape fit, refinement) on 4 cameras x 160 px (an A-pose: at
    this size the hull skeleton of harder poses is not reliable)."""
    from warpfit.synth import make_capture

    cap = make_capture(seed=11, cameras=4, size=160, pose="apose", device="cpu")
    res = warpfit.fit(cap, device="cpu", out=tmp_path / "real", progress=False, gt_samples=4000)
    r = res[0]
    assert r.metrics["mean_iou"] > 0.8, r.metrics
    assert set(r.metrics["objective"]) >= {"ik", "pose", "shape", "refine"}
    # 4 cameras: the hull was carved again and the frame fitted from both skeletons (skeleton_recarve="both")
    a = r.metrics["objective"]["ik"]["assignment"]
    assert a["skeleton"] in ("hull", "recarved") and a["skeleton_eq5"][a["skeleton"]] == min(a["skeleton_eq5"].values())
    doc = json.loads((tmp_path / "real" / "000000" / "hull_skeleton.json").read_text())
    assert doc["_meta"]["diagnostics"]["recarved"] == (a["skeleton"] == "recarved")
    # the optimiser lowered the paper's Eq. 5 from the initial pose
    assert r.metrics["objective"]["refine"]["eq5"] < r.metrics["objective"]["ik"]["eq5"]
    g = r.metrics["ground_truth"]
    assert g["surface_mean_mm"] < 30.0  # 160 px images: about 1.5 cm per pixel
    assert (tmp_path / "real" / "report.html").is_file()


def test_real_pipeline_with_a_known_shape(tmp_path):
    """Every real stage with the subject's shape given (the truth's): the shape is not moved, the pose is fitted
    coarse to fine (Eq. 5 down from the IK start) and the body lands on the truth."""
    from warpfit.synth import make_capture

    cap = make_capture(seed=11, cameras=4, size=160, pose="apose", device="cpu")
    known = np.asarray(cap.gt[0].params["shape"], np.float64)
    r = warpfit.fit(cap, device="cpu", progress=False, gt_samples=4000, shape=known, skeleton_recarve=False,
                    hull_resolution=64, escape=False)[0]
    np.testing.assert_array_equal(r.shape, known)
    o = r.metrics["objective"]
    assert "shape" not in o and o["refine"]["level"] == 1 and o["refine"]["eq5"] < o["ik"]["eq5"]
    assert r.metrics["ground_truth"]["surface_mean_mm"] < 30.0 and r.metrics["mean_iou"] > 0.8


def test_real_escape_restarts_never_raise_eq5(tmp_path, monkeypatch):
    """The escape step with every real stage (the restarts' IK and coarse fits, the refinement): forced on a tiny
    capture, it records its round, and the frame's Eq. 5 is never above the fit it started from."""
    from warpfit.pipeline import final_eq5
    from warpfit.synth import make_capture

    monkeypatch.setattr(FF, "ESCAPE_ROUNDS", 1)  # one round of the real restarts (ten coarse fits) is the point

    cap = make_capture(seed=11, cameras=4, size=160, pose="apose", device="cpu")
    r = warpfit.fit(cap, device="cpu", out=tmp_path / "esc", progress=False, evaluate=False, escape=True,
                    skeleton_recarve=False, hull_resolution=64, hypotheses=1, overlays=False)[0]
    e = r.metrics["objective"]["escape"]
    assert set(e["rounds"][0]["tried"]) == RESTARTS
    assert all(np.isfinite(v) for rnd in e["rounds"] for v in rnd["tried"].values())
    assert 1 <= len(e["rounds"]) <= FF.ESCAPE_ROUNDS and len(e["taken"]) <= len(e["rounds"])
    assert final_eq5(r.metrics["objective"]) <= e["eq5_before"]
    assert (e["eq5"] is not None) == e["kept"]
    assert "escape" in r.metrics["timings_s"] and (tmp_path / "esc" / "report.html").is_file()
    p = json.loads((tmp_path / "esc" / "000000" / "params.json").read_text())
    assert p["objective"]["escape"]["taken"] == e["taken"]


def test_cli_demo_prints_errors_and_report(standin, tmp_path, capsys, monkeypatch):
    _defaults(monkeypatch, gt_samples=1000, hull_resolution=64)  # stand-in fits are far from the truth: slow

    from warpfit.cli import main

    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "--size", "160", "--cameras", "4", "--seed", "11", "--device", "cpu",
               "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "surface distance mean" in text and "joints mean" in text and "IoU" in text
    assert f"report: {out / 'fit' / 'report.html'}" in text
    assert f"fitted body: {out / 'fit' / '000000' / 'body.png'}" in text and (out / "fit" / "000000" / "body.png").is_file()
    assert (out / "capture" / "cameras.json").is_file() and (out / "fit" / "000000" / "body.ply").is_file()
    # a second run into the same folder works (the capture is regenerated)
    assert main(["demo", "--out", str(out), "--size", "160", "--cameras", "4", "--device", "cpu", "--no-progress"]) == 0


@pytest.mark.parametrize("fine_eq5, kept", [(0.05, True), (0.2, False)])
def test_escape_restarts_a_poor_first_frame_and_keeps_a_lower_eq5(standin, synth_cap, monkeypatch, capsys, fine_eq5,
                                                                  kept):
    calls = []
    monkeypatch.setattr(OPT, "fit_frame", _optimizer_preferring_rested_arms(fine_eq5, calls))
    rng = np.random.default_rng(3)
    pose0 = rng.normal(0.0, 0.2, (22, 3))
    monkeypatch.setattr(IK, "skeleton_ik", lambda model, skel, views, *, shape=None, fit_shape=True, device=None: (
        (np.full(20, 0.5), pose0.copy(), np.zeros(3)), {"candidate": 0, "candidates": 1, "scores": [0.1],
                                                         "joints": None}))
    r = warpfit.fit(synth_cap, "0", device="cpu", progress=True, **FAST)[0]  # escape="auto", IoU 0.9 < 0.98
    assert f"{len(FIRST_FRAME_STAGES) + 1}/{len(FIRST_FRAME_STAGES) + 1}" in capsys.readouterr().err  # the bar counts it
    e = r.metrics["objective"]["escape"]
    # round 1: ten starts (RESTARTS), each the pose alone then shape + pose + shape (coarsest); "arms" lowers Eq. 5
    # from 0.1 to 0.01 and is taken; round 2 finds nothing 10 % lower; then the finer levels
    assert [s for s, p, _ in calls[3:]] == [("pose",), ("shape", "pose_shape")] * 20 + [("pose_shape",)]
    assert e["taken"] == ["arms"] and len(e["rounds"]) == 2 and e["rounds"][0]["tried"]["arms"] == 0.01
    assert set(e["rounds"][0]["tried"]) == RESTARTS
    assert e["kept"] is kept and e["eq5_before"] == 0.1 and e["eq5_after"] == fine_eq5
    assert e["eq5"] == (fine_eq5 if kept else None)
    assert "escape" in r.metrics["timings_s"]
    from warpfit.body.model import BodyModel
    from warpfit.fitting.escape import arms_at_rest

    if kept:
        np.testing.assert_array_equal(r.pose, arms_at_rest(BodyModel.load(), pose0))
        assert np.all(r.shape == 0) and r.metrics["objective"]["refine"]["eq5"] == fine_eq5
    else:
        np.testing.assert_array_equal(r.pose, pose0)
        np.testing.assert_array_equal(r.shape, np.full(20, 0.5))
    # "auto" stays off above escape_iou, False never runs, True always does (the first frame's 3 calls, then
    # 2 rounds of 10 starts x 2 fits and the finer levels)
    for opt, runs in (({"escape_iou": 0.85}, False), ({"escape": False}, False),
                      ({"escape": True, "escape_iou": 0.5}, True)):
        calls.clear()
        r = warpfit.fit(synth_cap, "0", device="cpu", progress=False, **{**FAST, **opt})[0]
        assert ("escape" in r.metrics["objective"]) is runs and len(calls) == (3 + 41 if runs else 3)
    # the gate is the lower of escape_iou and the IoU quantisation leaves a perfect fit (160 px: ~0.95)
    from warpfit.fitting import escape as E

    calls.clear()
    r = warpfit.fit(synth_cap, "0", device="cpu", progress=False, **FAST)[0]
    from warpfit.capture.masks import clean_masks

    q = E.quantisation_iou(clean_masks(synth_cap.masks[0]))  # the gate sees the cleaned masks (clean_masks=True)
    assert 0.9 < q < 0.98 and r.metrics["objective"]["escape"]["gate_iou"] == pytest.approx(q)
    monkeypatch.setattr(E, "quantisation_iou", lambda masks: 0.85)  # a fit at IoU 0.9 is then as good as it gets
    calls.clear()
    r = warpfit.fit(synth_cap, "0", device="cpu", progress=False, **FAST)[0]
    assert "escape" not in r.metrics["objective"] and len(calls) == 3
    for bad in ({"escape": "yes"}, {"escape_iou": 1.5}, {"escape_iou": "x"}):
        with pytest.raises(InputError, match="escape"):
            warpfit.fit(synth_cap, "0", device="cpu", progress=False, **{**FAST, **bad})
