"""Synthetic captures (warpfit.synth, warpfit.body.poses, `warpfit synth`): masks against an independent OpenCV
re-rendering of the ground-truth mesh, determinism, camera ring, fill, ground truth, noise, walk, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ref_synth import read_cameras_json, render_silhouette
from synth_cases import SIZE, _iou, _read_mask, _tree_hashes, model  # noqa: F401


# --- the acceptance check: masks == an independent re-rendering of gt/body.ply ------------------------------
@pytest.mark.parametrize("seed,distortion", [(4, False), (7, True)])
def test_masks_match_independent_rerendering(tmp_path, model, seed, distortion):
    import trimesh

    from warpfit.synth import synthesize

    out = synthesize(tmp_path / "cap", cameras=6, size=SIZE, seed=seed, distortion=distortion, device="cpu",
                     model=model)
    cams = read_cameras_json(out / "cameras.json")
    assert sorted(cams) == [f"cam{k:02d}" for k in range(6)]
    if distortion:
        assert any(c["dist"][0] != 0 for c in cams.values()), "distortion=True must distort some camera"
    else:
        assert all(not np.any(c["dist"]) for c in cams.values())
    mesh = trimesh.load(out / "gt" / "000000" / "body.ply", process=False)
    assert mesh.faces.shape == model.faces.shape and len(mesh.vertices) == model.num_vertices
    for name, cam in sorted(cams.items()):
        mask = _read_mask(out / "masks" / name / "000000.png")
        assert mask.shape == (cam["height"], cam["width"]) == (SIZE, SIZE)
        ref = render_silhouette(mesh.vertices, mesh.faces, cam)
        assert ref.sum() > 1000, f"{name}: the reference sees almost nothing"
        assert _iou(mask, ref) >= 0.995, f"{name}: IoU {_iou(mask, ref):.4f} with the re-rendering"
        assert (mask == ref).mean() >= 0.995


def test_rerendering_reference_detects_a_wrong_camera(tmp_path, model):
    """Negative control: the same check against a camera moved by 2 cm must fail."""
    import trimesh

    from warpfit.synth import synthesize

    out = synthesize(tmp_path / "cap", cameras=2, size=SIZE, seed=4, device="cpu", model=model)
    cam = read_cameras_json(out / "cameras.json")["cam00"]
    mesh = trimesh.load(out / "gt" / "000000" / "body.ply", process=False)
    mask = _read_mask(out / "masks" / "cam00" / "000000.png")
    cam["t"] = cam["t"] + [0.02, 0.0, 0.0]
    assert _iou(mask, render_silhouette(mesh.vertices, mesh.faces, cam)) < 0.99


# --- determinism ---------------------------------------------------------------------------------------------
def test_same_seed_same_files_different_seed_different(tmp_path, model):
    from warpfit.synth import synthesize

    kw = dict(cameras=3, size=96, frames=2, noise="realistic", device="cpu", model=model)
    a = _tree_hashes(synthesize(tmp_path / "a", seed=11, **kw))
    b = _tree_hashes(synthesize(tmp_path / "b", seed=11, **kw))
    c = _tree_hashes(synthesize(tmp_path / "c", seed=12, **kw))
    assert a == b
    assert set(a) == set(c)
    for name in ("cameras.json", "gt/000000/body.ply", "gt/000000/params.json", "masks/cam00/000000.png"):
        assert a[name] != c[name], name
    expected = {"cameras.json", "intri.yml", "extri.yml"} | {
        f"masks/cam{k:02d}/{f:06d}.png" for k in range(3) for f in range(2)} | {
        f"gt/{f:06d}/{n}" for f in range(2) for n in ("body.ply", "joints.json", "params.json")}
    assert set(a) == expected


def test_noise_does_not_change_body_or_cameras(model):
    from warpfit.synth import make_capture

    clean = make_capture(seed=5, cameras=3, size=128, device="cpu", model=model)
    noisy = make_capture(seed=5, cameras=3, size=128, noise="realistic", device="cpu", model=model)
    np.testing.assert_array_equal(clean.gt[0].vertices, noisy.gt[0].vertices)
    for a, b in zip(clean.cameras, noisy.cameras):
        np.testing.assert_array_equal(a.K, b.K)
        np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(clean.masks[0], noisy.clean_masks[0])
    assert not np.array_equal(noisy.masks[0], noisy.clean_masks[0])


# --- scene: fill, ring, in front, ground truth ----------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_person_fills_60_to_80_percent_and_cameras_on_the_ring(model, seed):
    from warpfit.synth import make_capture

    cap = make_capture(seed=seed, cameras=5, size=160, device="cpu", model=model)
    verts = cap.gt[0].vertices
    centre = 0.5 * (verts.min(0) + verts.max(0))
    az = []
    for cam, mask in zip(cap.cameras, cap.masks[0]):
        rows = np.nonzero(mask.any(axis=1))[0]
        cols = np.nonzero(mask.any(axis=0))[0]
        fill = (rows.max() - rows.min() + 1) / cam.height
        assert 0.6 <= fill <= 0.8, f"{cam.name}: person spans {fill:.3f} of the image height"
        assert rows.min() > 0 and cols.min() > 0 and rows.max() < cam.height - 1 and cols.max() < cam.width - 1
        c = cam.center
        assert 3.5 <= np.hypot(c[0], c[1]) <= 4.5 and 1.0 <= c[2] <= 2.5, f"{cam.name} at {c}"
        look = (centre - c) / np.linalg.norm(centre - c)
        assert cam.forward @ look > np.cos(np.radians(0.5)), f"{cam.name} does not look at the body"
        assert cam.width == cam.height == 160 and cam.K[0, 0] == cam.K[1, 1]
        z = cam.to_camera(verts)[:, 2]
        assert z.min() > 1.0, f"{cam.name}: body not in front of the camera"
        az.append(np.arctan2(c[1], c[0]))
    a = np.sort(np.mod(az, 2 * np.pi))
    gaps = np.diff(np.append(a, a[0] + 2 * np.pi))  # neighbours: even spacing +-20 % jitter on each camera
    assert np.all(gaps > 0.59 * 2 * np.pi / 5) and np.all(gaps < 1.41 * 2 * np.pi / 5), gaps


def test_ground_truth_files_match_the_model(tmp_path, model):
    import trimesh

    from warpfit.synth import synthesize

    out = synthesize(tmp_path / "cap", cameras=2, size=96, seed=21, device="cpu", model=model)
    gt = out / "gt" / "000000"
    params = json.loads((gt / "params.json").read_text())
    joints = json.loads((gt / "joints.json").read_text())
    for key in ("shape", "pose", "translation", "pose_name", "seed", "model"):
        assert key in params, key
    assert params["seed"] == 21 and params["model"]["provenance"] == model.provenance
    shape, pose = np.array(params["shape"]), np.array(params["pose"])
    assert shape.shape == (model.num_shape,) and pose.shape == (model.num_joints, 3)
    assert np.all(np.abs(shape) <= 2.5)
    body = model.forward(shape=shape, pose=pose, translation=np.array(params["translation"]))
    assert list(joints) == list(model.canonical_names)
    for name, p in body.canonical_joints.items():
        np.testing.assert_allclose(joints[name], p, atol=1e-9, err_msg=name)
    mesh = trimesh.load(gt / "body.ply", process=False)
    np.testing.assert_allclose(mesh.vertices, body.vertices, atol=1e-5)  # float32 PLY
    np.testing.assert_array_equal(mesh.faces, model.faces)
    assert abs(body.vertices[:, 2].min()) < 1e-9, "feet must touch the floor"
    pelvis = body.canonical_joints["pelvis"]
    assert np.all(np.abs(pelvis[:2]) <= 0.3 + 1e-9)


def test_yml_pair_reads_back_equal_to_cameras_json(tmp_path, model):
    import cv2

    from warpfit.capture.calibration import load_cameras
    from warpfit.synth import synthesize

    out = synthesize(tmp_path / "cap", cameras=4, size=96, seed=2, distortion=True, device="cpu", model=model)
    doc = json.loads((out / "cameras.json").read_text())
    assert doc["units"] == "m" and doc["up"] == [0.0, 0.0, 1.0]
    from_json, meta = load_cameras(out / "cameras.json")
    from_yml, _ = load_cameras(out / "intri.yml")
    assert [c.name for c in from_json] == [c.name for c in from_yml]
    for a, b in zip(from_json, from_yml):
        assert (a.width, a.height) == (b.width, b.height)
        for attr in ("K", "R", "t", "dist"):
            np.testing.assert_allclose(getattr(a, attr), getattr(b, attr), atol=1e-9, err_msg=f"{a.name}.{attr}")
    # and OpenCV's own reader sees the same numbers (quoted names, !!opencv-matrix)
    fs = cv2.FileStorage(str(out / "extri.yml"), cv2.FILE_STORAGE_READ)
    R = cv2.Rodrigues(fs.getNode("R_cam01").mat())[0]
    np.testing.assert_allclose(R, from_json[1].R, atol=1e-9)
    fs.release()


def test_capture_folder_round_trips_through_capture_open(tmp_path, model):
    from warpfit.capture.folder import Capture
    from warpfit.synth import make_capture

    cap = make_capture(seed=8, cameras=3, size=96, frames=2, motion="walk", noise="realistic", device="cpu",
                       model=model)
    root = cap.write(tmp_path / "cap")
    back = Capture.open(root)
    assert [c.name for c in back.cameras] == [c.name for c in cap.cameras] and back.frames == [0, 1]
    for k in back.frames:
        np.testing.assert_array_equal(back.masks(k), cap.masks[k])


# --- noise ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 5])
def test_realistic_noise_is_bounded_and_one_camera_has_a_false_positive(model, seed):
    from warpfit.synth import make_capture

    cap = make_capture(seed=seed, cameras=6, size=SIZE, noise="realistic", device="cpu", model=model)
    clean, noisy = cap.clean_masks[0], cap.masks[0]
    assert noisy.dtype == np.uint8 and set(np.unique(noisy)) <= {0, 1}
    outside = []
    for i, cam in enumerate(cap.cameras):
        iou = _iou(noisy[i], clean[i])
        assert 0.85 <= iou <= 0.99, f"{cam.name}: IoU vs clean {iou:.3f}"
        ys, xs = np.nonzero(clean[i])
        e = int(0.15 * (ys.max() - ys.min()))
        box = np.zeros(clean[i].shape, bool)
        box[max(ys.min() - e, 0):ys.max() + e + 1, max(xs.min() - e, 0):xs.max() + e + 1] = True
        outside.append(int((noisy[i].astype(bool) & ~box).sum()))
    with_blob = [cam.name for cam, n in zip(cap.cameras, outside) if n > 0.01 * clean.sum() / len(clean)]
    assert with_blob == [cap.info["false_positive_camera"]], outside


def test_noise_is_deterministic_and_changes_with_the_seed():
    from warpfit.capture.cameras import look_at
    from warpfit.synth import add_realistic_noise

    cams = [look_at(f"c{k}", (4 * np.cos(k), 4 * np.sin(k), 1.5), (0, 0, 0.9), width=120, height=120, focal=150.0)
            for k in range(2)]
    masks = np.zeros((2, 120, 120), np.uint8)
    masks[:, 20:100, 45:75] = 1
    a, ra = add_realistic_noise(masks, cams, np.random.default_rng(3), feet_xy=(0.0, 0.0), fp_camera=1)
    b, rb = add_realistic_noise(masks, cams, np.random.default_rng(3), feet_xy=(0.0, 0.0), fp_camera=1)
    c, _ = add_realistic_noise(masks, cams, np.random.default_rng(4), feet_xy=(0.0, 0.0), fp_camera=1)
    np.testing.assert_array_equal(a, b)
    assert ra == rb and ra["false_positive_camera"] == "c1"
    assert not np.array_equal(a, c)
    np.testing.assert_array_equal(masks[:, 20:100, 45:75], 1)  # input untouched


# --- motion and poses ----------------------------------------------------------------------------------------
def test_walk_translates_and_changes_pose_with_the_same_shape(model):
    from warpfit.body.poses import rot_z
    from warpfit.synth import FPS, WALK_SPEED_M_S, make_capture

    cap = make_capture(seed=3, cameras=2, size=96, frames=4, motion="walk", device="cpu", model=model)
    params = [g.params for g in cap.gt]
    assert all(p["pose_name"] == "walk" for p in params)
    shapes = np.array([p["shape"] for p in params])
    assert np.all(shapes == shapes[0])
    pelvis = np.array([g.joints["pelvis"] for g in cap.gt])
    steps = np.diff(pelvis[:, :2], axis=0)
    np.testing.assert_allclose(np.linalg.norm(steps, axis=1), WALK_SPEED_M_S / FPS, rtol=1e-6)
    facing = (rot_z(params[0]["yaw_rad"]) @ [0.0, -1.0, 0.0])[:2]
    assert np.all(steps @ facing > 0.99 * WALK_SPEED_M_S / FPS), "the body walks where it faces"
    poses = np.array([p["pose"] for p in params])
    assert np.all(np.abs(np.diff(poses[:, 1:], axis=0)).max(axis=(1, 2)) > 0.01), "the pose changes"
    for g in cap.gt:
        assert abs(g.vertices[:, 2].min()) < 1e-9
    assert not np.array_equal(cap.masks[0], cap.masks[1])


@pytest.mark.parametrize("fps", [100.0, 12.5])
def test_walk_frame_rate_scales_the_motion_between_frames(model, fps):
    from warpfit.body.poses import GAIT_CYCLE_S
    from warpfit.synth import FPS, WALK_SPEED_M_S, make_capture

    base = make_capture(seed=3, cameras=2, size=64, frames=3, motion="walk", device="cpu", model=model)
    cap = make_capture(seed=3, cameras=2, size=64, frames=3, motion="walk", device="cpu", model=model, fps=fps)
    pelvis = np.array([g.joints["pelvis"] for g in cap.gt])
    np.testing.assert_allclose(np.linalg.norm(np.diff(pelvis[:, :2], axis=0), axis=1), WALK_SPEED_M_S / fps,
                               rtol=1e-6)
    phases = [g.params["gait_phase"] for g in cap.gt]
    np.testing.assert_allclose(np.mod(np.diff(phases), 1.0), 1.0 / (fps * GAIT_CYCLE_S), rtol=1e-9)  # (wraps at 1)
    # the same draws: the first frame's pose and body, then the pose moves fps / 25 times slower
    np.testing.assert_array_equal(cap.gt[0].params["pose"], base.gt[0].params["pose"])
    np.testing.assert_array_equal(cap.gt[0].params["shape"], base.gt[0].params["shape"])
    step = np.abs(np.subtract(cap.gt[1].params["pose"], cap.gt[0].params["pose"])).max()
    step0 = np.abs(np.subtract(base.gt[1].params["pose"], base.gt[0].params["pose"])).max()
    assert 0.5 < (step / step0) / (FPS / fps) < 2.0  # (axis-angle of the gait is not linear in the phase)
    assert cap.gt[0].params["fps"] == fps and cap.info["fps"] == fps


def test_long_walk_goes_round_a_circle_inside_the_ring(model):
    from warpfit.body.poses import rot_z
    from warpfit.synth import FPS, WALK_CIRCLE_RADIUS_M, WALK_SPEED_M_S, make_capture

    cap = make_capture(seed=6, cameras=2, size=64, frames=44, motion="walk", device="cpu", model=model)
    assert cap.gt[0].params["path"] == "circle"
    pelvis = np.array([g.joints["pelvis"][:2] for g in cap.gt])
    steps = np.diff(pelvis, axis=0)
    np.testing.assert_allclose(np.linalg.norm(steps, axis=1), WALK_SPEED_M_S / FPS, rtol=1e-3)
    for g, d in zip(cap.gt, steps):
        facing = (rot_z(g.params["yaw_rad"]) @ [0.0, -1.0, 0.0])[:2]
        assert facing @ d / np.linalg.norm(d) > 0.999
    # a circle of the announced radius about the drawn offset
    centre = np.array(cap.gt[0].params["path_centre_xy"])
    assert np.all(np.abs(centre) <= 0.3)
    np.testing.assert_allclose(np.linalg.norm(pelvis - centre, axis=1), WALK_CIRCLE_RADIUS_M, atol=1e-9)
    for g in cap.gt:
        assert abs(g.vertices[:, 2].min()) < 1e-9
        for cam in cap.cameras:
            assert cam.to_camera(g.vertices)[:, 2].min() > 1.0
    for masks in cap.masks:
        assert all(m.any() and not m[0].any() and not m[-1].any() for m in masks)


@pytest.mark.parametrize("kind", ["apose", "arms_down", "arm_raised", "elbows_bent", "stride", "crouch"])
def test_every_pose_kind_stands_on_the_floor(model, kind):
    from warpfit.body.poses import POSE_KINDS
    from warpfit.synth import make_capture

    assert kind in POSE_KINDS
    cap = make_capture(seed=1, cameras=1, size=64, pose=kind, device="cpu", model=model)
    g = cap.gt[0]
    assert g.params["pose_name"] == kind
    assert np.all(np.isfinite(g.vertices)) and np.all(np.isfinite(g.params["pose"]))
    assert abs(g.vertices[:, 2].min()) < 1e-9
    height = g.vertices[:, 2].max()
    assert 1.2 < height < 2.4, f"{kind}: top of the body at {height:.2f} m"
    j = g.joints
    if kind == "arm_raised":
        side = g.params["angles_deg"]["raised"]
        assert j[f"{side}_wrist"][2] > j[f"{side}_shoulder"][2] + 0.15
    if kind == "arms_down":
        for s in ("left", "right"):
            assert j[f"{s}_wrist"][2] < j[f"{s}_elbow"][2] < j[f"{s}_shoulder"][2]
    if kind == "crouch":
        assert j["pelvis"][2] < model.forward(shape=g.params["shape"]).canonical_joints["pelvis"][2] - 0.03


def test_build_pose_aims_limbs_where_asked(model, rng):
    from warpfit.body.poses import build_pose, limb_direction, rest_joints_of

    shape = np.clip(rng.standard_normal(model.num_shape), -2.5, 2.5)
    rest = rest_joints_of(model, shape)
    angles = {"left_arm": (120.0, 20.0), "right_arm": (15.0, -30.0), "left_elbow": 60.0,
              "left_leg": (5.0, 30.0), "left_knee": 45.0, "lean": 12.0}
    body = model.forward(shape=shape, pose=build_pose(model, rest, angles))
    j = body.canonical_joints

    def direction(a, b):
        d = j[b] - j[a]
        return d / np.linalg.norm(d)

    for side, sgn, arm in (("left", 1, angles["left_arm"]), ("right", -1, angles["right_arm"])):
        want = limb_direction(sgn, *arm)
        assert direction(f"{side}_shoulder", f"{side}_elbow") @ want > np.cos(np.radians(0.1))
    np.testing.assert_allclose(direction("left_hip", "left_knee"), limb_direction(1, 5.0, 30.0), atol=1e-6)
    upper, fore = direction("left_shoulder", "left_elbow"), direction("left_elbow", "left_wrist")
    assert abs(np.degrees(np.arccos(upper @ fore)) - 60.0) < 0.1
    thigh, shank = direction("left_hip", "left_knee"), direction("left_knee", "left_ankle")
    assert abs(np.degrees(np.arccos(thigh @ shank)) - 45.0) < 0.1
    # negative control: a different abduction is detected by the same check
    assert direction("left_shoulder", "left_elbow") @ limb_direction(1, 110.0, 20.0) < np.cos(np.radians(5))


# --- arguments and CLI ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs,word", [
    (dict(cameras=0), "cameras"), (dict(size=10), "size"), (dict(frames=0), "frames"),
    (dict(noise="heavy"), "noise"), (dict(motion="run"), "motion"), (dict(pose="tpose"), "pose"),
    (dict(seed=-1), "seed"), (dict(fps=0.5), "fps"), (dict(fps=float("nan")), "fps"), (dict(fps="25"), "fps"),
])
def test_bad_arguments_raise_input_error(kwargs, word):
    from warpfit.errors import InputError
    from warpfit.synth import make_capture

    with pytest.raises(InputError, match=word):
        make_capture(**kwargs)


def test_cli_writes_the_folder(tmp_path, capsys):
    from warpfit.cli import main

    out = tmp_path / "cap"
    assert main(["synth", str(out), "--cameras", "3", "--size", "96", "--seed", "2", "--device", "cpu"]) == 0
    assert (out / "cameras.json").is_file() and (out / "intri.yml").is_file() and (out / "extri.yml").is_file()
    assert sorted(p.name for p in (out / "masks").iterdir()) == ["cam00", "cam01", "cam02"]
    assert (out / "gt" / "000000" / "params.json").is_file()
    assert "synth: wrote" in capsys.readouterr().out
    # an existing non-empty folder needs --overwrite
    assert main(["synth", str(out), "--size", "96", "--cameras", "2", "--device", "cpu"]) == 2
    assert main(["synth", str(out), "--size", "96", "--cameras", "2", "--device", "cpu", "--overwrite"]) == 0
    assert sorted(p.name for p in (out / "masks").iterdir()) == ["cam00", "cam01"]


def test_cli_writes_a_preset(tmp_path):
    from warpfit.cli import main

    out = tmp_path / "cap"
    assert main(["synth", str(out), "--cameras", "2", "--size", "96", "--noise", "holes", "--device", "cpu"]) == 0
    assert json.loads((out / "gt" / "000000" / "params.json").read_text())["noise"]["kind"] == "holes"


@pytest.mark.parametrize("argv", [["--cameras", "0"], ["--size", "10"], ["--noise", "loud"]])
def test_cli_bad_arguments_exit_2_with_one_line(tmp_path, capsys, argv):
    from warpfit.cli import main

    assert main(["synth", str(tmp_path / "x"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("warpfit: error:") and "\n" not in err, err
    assert not (tmp_path / "x").exists()


def test_cli_help_names_every_pose_kind():
    from warpfit.commands import synth as cmd
    from warpfit.body.poses import POSE_KINDS

    assert [k.strip() for k in cmd.POSE_KINDS.split(",")] == list(POSE_KINDS)
