"""The synthetic scene: a random body of the model in a pose, cameras on a ring, rasterized masks, the folder."""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import ConvexHull

from ..body.poses import (
    GAIT_CYCLE_S,
    POSE_KINDS,
    build_pose,
    gait_angles,
    make_pose,
    rest_joints_of,
    rot_z,
    with_yaw,
)
from ..capture.calibration.easymocap import save_easymocap
from ..capture.calibration.warpfit_json import save_cameras_json
from ..capture.cameras import Camera, look_at
from ..errors import InputError
from ..fileio import atomic_write, write_json, write_ply
from ..ops import rasterize_masks
from ..validate import check_positive_int
from .bodies import make_body
from .noise import PRESETS, add_preset_noise, add_realistic_noise, draw_preset, face_parts, perturbed_camera

SYNTH_VERSION = 1  # bump when the same seed would give a different capture

NOISE_KINDS = ("none", "realistic") + PRESETS  # the presets: one kind of real mask error each (noise.py)
MOTIONS = ("static", "walk")
MIN_SIZE, MAX_SIZE = 32, 4096  # pixels (the rasterizer's limit)
MAX_CAMERAS = 64

SHAPE_CLIP = 2.5  # sigma
OFFSET_M = 0.3  # body placed within +-0.3 m of the origin (x, y)
RING_RADIUS_M = (3.5, 4.5)
RING_HEIGHT_M = (1.0, 2.5)
AZIMUTH_JITTER = 0.2  # fraction of the even spacing
FILL = (0.62, 0.78)  # drawn fraction of the image height the person spans (60-80 % with a margin)
MAX_WIDTH_FILL = 0.9  # the person never spans more than this fraction of the image width
DISTORTION_K1 = 0.02  # |k1| of the cameras that get lens distortion

FPS = 25.0  # the default frame rate of a walk
FPS_RANGE = (1.0, 1000.0)
WALK_SPEED_M_S = 1.2  # 4.8 cm per frame at 25 fps
WALK_STRAIGHT_MAX_M = 2.0  # longer walks go round a circle (42+ frames)
WALK_CIRCLE_RADIUS_M = 1.0


@dataclass
class GroundTruth:
    """The true body of one frame.

    vertices: (V, 3) float64 world, metres; faces: (F, 3) int32; joints: the 16 canonical joints
    ``{name: (3,) metres}``; params: the JSON-ready dict written to ``gt/<frame>/params.json``
    (shape, pose, translation, pose_name, seed, model provenance, ...).
    """
    vertices: np.ndarray
    faces: np.ndarray
    joints: dict
    params: dict


@dataclass
class SynthCapture:
    """A synthetic capture in memory.

    cameras: K :class:`~warpfit.capture.cameras.Camera` sorted by name, as calibrated (noise ``calib``: one of
    them off); frames: [0, ..., N-1]; masks[frame]: (K, H, W) uint8 0/1 as written to disk (noisy unless
    ``noise="none"``); clean_masks[frame]: the exact rasterization; gt[frame]: :class:`GroundTruth`; up: (3,)
    world up; info: the noise draws (``false_positive_camera``, ``preset`` etc.) and the generator settings;
    true_cameras: the cameras the masks were rendered with (None: ``cameras``).
    """
    cameras: list
    frames: list
    masks: list
    clean_masks: list
    gt: list
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    seed: int = 0
    noise: str = "none"
    motion: str = "static"
    info: dict = field(default_factory=dict)
    true_cameras: list | None = None

    def write(self, out, *, overwrite: bool = False, progress: bool = False) -> Path:
        """Write this capture as a capture folder (FORMATS.md) under ``out``; returns its Path."""
        root = _prepare_folder(out, overwrite)
        bar = _bar(len(self.frames) * len(self.cameras), progress)
        for k in self.frames:
            _write_frame(root, self.cameras, k, self.masks[k], self.gt[k], bar)
        bar.close()
        _write_calibration(root, self.cameras, self.up)
        return root


# --- the plan: body, poses, cameras (everything but the pixels) -------------------------------------------
@dataclass
class _Plan:
    model: object
    seed: int
    shape: np.ndarray
    body: object  # bodies.SynthBody: the model's body of ``shape``, or an off-family one
    cameras: list
    frames: list  # per frame: dict(pose, translation, pose_name, extra)
    noise: str
    motion: str
    noise_rng: np.random.Generator
    fp_camera: int | None
    info: dict
    preset: dict | None = None  # a preset's capture-wide draws (noise.draw_preset)
    calibration: list | None = None  # the cameras as written (noise "calib"), else None: the true ones
    extra_frames: dict = field(default_factory=dict)  # frame number -> plan of a frame outside 0..N-1 (sync)
    face_joint: np.ndarray | None = None  # the joint dominating each face (presets missing, hands)


def _check_args(cameras, size, frames, noise, motion, pose, fps=FPS):
    cameras = check_positive_int("cameras", cameras, MAX_CAMERAS)
    if (isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating))
            or not FPS_RANGE[0] <= float(fps) <= FPS_RANGE[1]):
        raise InputError(f"argument 'fps' expects a frame rate in [{FPS_RANGE[0]:g}, {FPS_RANGE[1]:g}] frames per "
                         f"second but got {fps!r}")
    frames = check_positive_int("frames", frames)
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not MIN_SIZE <= size <= MAX_SIZE:
        raise InputError(f"argument 'size' expects an integer number of pixels in [{MIN_SIZE}, {MAX_SIZE}] "
                         f"but got {size!r}")
    if noise not in NOISE_KINDS:
        raise InputError(f"argument 'noise' expects one of {', '.join(NOISE_KINDS)} but got {noise!r}")
    if motion not in MOTIONS:
        raise InputError(f"argument 'motion' expects one of {', '.join(MOTIONS)} but got {motion!r}")
    if pose is not None and pose not in POSE_KINDS:
        raise InputError(f"argument 'pose' expects one of {', '.join(POSE_KINDS)} (or None: random) but got {pose!r}")
    if pose is not None and motion == "walk":
        raise InputError("argument 'pose' cannot be combined with motion='walk' (the gait sets the pose)")
    if noise == "sync" and motion != "walk":
        raise InputError("argument 'noise' = 'sync' needs motion='walk' (a static pose looks the same in every "
                         "frame, so a camera out of sync shows nothing)")
    return cameras, int(size), frames


def _model_record(model) -> dict:
    """Which model made the ground truth: its provenance, file name and content hash (no absolute path)."""
    rec = {"num_shape": int(model.num_shape), "num_joints": int(model.num_joints),
           "joint_names": list(model.joint_names), "provenance": getattr(model, "provenance", None)}
    path = getattr(model, "path", None)
    if path and os.path.isfile(path):
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        rec["file"] = os.path.basename(path)
        rec["sha256"] = h.hexdigest()
    return rec


def _posed(body, pose, offset_xy):
    """The translation putting the posed body's pelvis above ``offset_xy`` and its lowest vertex on z = 0,
    and the translated vertices (V, 3) (the ground truth itself is ``body.forward`` of the stored params)."""
    out = body.forward(pose)
    pelvis = out.canonical_joints["pelvis"]
    translation = np.array([offset_xy[0] - pelvis[0], offset_xy[1] - pelvis[1], -out.vertices[:, 2].min()])
    return translation, out.vertices + translation


def _outline(vertices) -> np.ndarray:
    """The convex hull's vertices of ``vertices`` (N, 3): every extreme of any perspective view is among them."""
    return np.asarray(vertices)[ConvexHull(vertices).vertices]


def _plan_frames(body, motion, pose_kind, frames, rng, fps=FPS, extra=()):
    """Per-frame poses and placements (see :func:`make_capture`), the outline (n, 3) of all frames' bodies
    together (the vertices of the convex hull of their union), which the cameras frame, and {k: plan} of the
    walk's frame numbers ``extra`` outside 0..frames-1 (the same motion continued; not in the outline)."""
    model, shape = body.model, body.shape
    yaw = float(rng.uniform(-np.pi, np.pi))
    offset = rng.uniform(-OFFSET_M, OFFSET_M, 2)
    out = []
    if motion == "static":
        kind = pose_kind if pose_kind is not None else POSE_KINDS[int(rng.integers(len(POSE_KINDS)))]
        pose, angles = make_pose(model, kind, rng, shape)
        pose = with_yaw(pose, yaw)
        translation, verts = _posed(body, pose, offset)
        for k in range(frames):
            out.append({"pose": pose, "translation": translation, "pose_name": kind,
                        "extra": {"yaw_rad": yaw, "angles_deg": angles}})
        return out, _outline(verts), {}
    # walk: a gait cycle along the facing direction. A short walk (<= 2 m) is a straight line centred on the
    # drawn offset; a longer one goes round a 1 m circle about it, so the person never leaves the ring.
    rest = rest_joints_of(model, shape)
    step = WALK_SPEED_M_S / fps
    circle = step * (frames - 1) > WALK_STRAIGHT_MAX_M
    theta0 = yaw - np.pi  # circle: start where the body's facing is the counter-clockwise tangent
    phase0 = float(rng.uniform(0.0, 1.0))
    amplitude = float(rng.uniform(0.85, 1.1))
    outline = None
    beyond = {}
    for k in [*range(frames), *extra]:
        phase = (phase0 + k / (fps * GAIT_CYCLE_S)) % 1.0
        angles = gait_angles(phase, amplitude=amplitude)
        if circle:
            theta = theta0 + k * step / WALK_CIRCLE_RADIUS_M
            heading = theta + np.pi
            where = offset + WALK_CIRCLE_RADIUS_M * np.array([np.cos(theta), np.sin(theta)])
        else:
            heading = yaw
            facing = rot_z(yaw) @ np.array([0.0, -1.0, 0.0])
            where = offset + (k - (frames - 1) / 2.0) * step * facing[:2]
        pose = with_yaw(build_pose(model, rest, angles), heading)
        translation, verts = _posed(body, pose, where)
        if not 0 <= k < frames:
            beyond[k] = {"pose": pose, "translation": translation}
            continue
        outline = _outline(verts if outline is None else np.concatenate([outline, _outline(verts)]))
        out.append({"pose": pose, "translation": translation, "pose_name": "walk",
                    "extra": {"yaw_rad": float(heading), "gait_phase": phase, "gait_amplitude": amplitude,
                              "speed_m_s": WALK_SPEED_M_S, "fps": fps, "path": "circle" if circle else "straight",
                              "path_centre_xy": offset.tolist()}})
    return out, outline, beyond


def place_cameras(points, count: int, size: int, rng: np.random.Generator, *, distortion: bool = False):
    """``count`` square cameras of ``size`` pixels on a ring around ``points`` ((N, 3) metres, world z up).

    Ring centred on the world z axis: radius 3.5-4.5 m, height 1.0-2.5 m, azimuths evenly spread from a random
    start with +-20 % jitter of the spacing; each looks at the centre of the points' bounding box, its focal
    length makes the points span a drawn 62-78 % of the image height (at most 90 % of the width), and its
    principal point centres them. distortion: k1 = +-0.02 on a random half of the cameras (else zeros).
    Returns the cameras named ``cam00``, ``cam01``, ... .
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    target = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    spacing = 2.0 * np.pi / count
    start = rng.uniform(0.0, 2.0 * np.pi)
    width = max(2, len(str(count - 1)))
    cams = []
    for k in range(count):
        az = start + k * spacing + rng.uniform(-AZIMUTH_JITTER, AZIMUTH_JITTER) * spacing
        radius = rng.uniform(*RING_RADIUS_M)
        eye = np.array([radius * np.cos(az), radius * np.sin(az), rng.uniform(*RING_HEIGHT_M)])
        fill = rng.uniform(*FILL)
        k1 = rng.uniform(-DISTORTION_K1, DISTORTION_K1) if (distortion and rng.random() < 0.5) else 0.0
        dist = np.array([k1, 0.0, 0.0, 0.0, 0.0])
        name = f"cam{k:0{width}d}"
        # pixels scale linearly with the focal length (distortion acts before K), so one probe suffices
        probe = look_at(name, eye, target, width=size, height=size, focal=1000.0, dist=dist)
        uv, _ = probe.project(pts)
        ext = uv.max(axis=0) - uv.min(axis=0)
        focal = 1000.0 * min(fill * size / ext[1], MAX_WIDTH_FILL * size / ext[0])
        K = probe.K.copy()
        K[0, 0] = K[1, 1] = focal
        cam = Camera(name, size, size, K.copy(), probe.R, probe.t, dist)  # Camera freezes its arrays
        uv, _ = cam.project(pts)
        K[0, 2] += (size - 1) / 2.0 - 0.5 * (uv[:, 0].min() + uv[:, 0].max())
        K[1, 2] += (size - 1) / 2.0 - 0.5 * (uv[:, 1].min() + uv[:, 1].max())
        cams.append(Camera(name, size, size, K, probe.R, probe.t, dist))
    return cams


def _plan(seed, cameras, size, frames, noise, motion, pose, distortion, model, fps=FPS, body="family") -> _Plan:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"argument 'seed' expects a non-negative integer but got {seed!r}")
    cameras, size, frames = _check_args(cameras, size, frames, noise, motion, pose, fps)
    if model is None:
        from ..body.model import BodyModel

        model = BodyModel.load()
    body_rng, pose_rng, cam_rng, noise_rng, off_rng = (np.random.default_rng(s)
                                                       for s in np.random.SeedSequence(int(seed)).spawn(5))
    shape = np.clip(body_rng.standard_normal(model.num_shape), -SHAPE_CLIP, SHAPE_CLIP)
    synth_body = make_body(model, shape, body, off_rng)  # the same shape, pose and noise streams as "family"
    # a sync camera may show a frame before the first or after the last: the walk continued there
    extra = (-2, -1, frames, frames + 1) if noise == "sync" else ()
    plan_frames, outline, beyond = _plan_frames(synth_body, motion, pose, frames, pose_rng, float(fps), extra)
    cams = place_cameras(outline, cameras, size, cam_rng, distortion=distortion)  # every frame fits every camera
    fp_camera = int(noise_rng.integers(cameras)) if noise == "realistic" else None
    info = {"synth_version": SYNTH_VERSION, "seed": int(seed), "cameras": cameras, "size": size, "frames": frames,
            "noise": noise, "motion": motion, "fps": float(fps), "distortion": bool(distortion),
            "false_positive_camera": None if fp_camera is None else cams[fp_camera].name,
            "model": _model_record(model), **({"body": synth_body.info} if synth_body.info else {})}
    plan = _Plan(model, int(seed), shape, synth_body, cams, plan_frames, noise, motion, noise_rng, fp_camera, info)
    if noise in PRESETS:
        plan.preset = draw_preset(noise, cameras, noise_rng)
        plan.extra_frames = beyond
        rec = {k: v for k, v in plan.preset.items() if k not in ("camera", "cameras")}
        if "camera" in plan.preset:
            rec["camera"] = cams[plan.preset["camera"]].name
        if "cameras" in plan.preset:
            rec["cameras"] = [cams[i].name for i in plan.preset["cameras"]]
        info["preset"] = rec
        if noise == "calib":
            i = plan.preset["camera"]
            plan.calibration = [perturbed_camera(c, plan.preset) if j == i else c for j, c in enumerate(cams)]
        if noise in ("missing", "hands"):
            plan.face_joint = face_parts(model, model.faces)
    return plan


def _render(plan: _Plan, k: int, device=None):
    """(clean masks, observed masks, GroundTruth) of frame ``k``."""
    f = plan.frames[k]
    body = plan.body.forward(f["pose"], f["translation"])
    faces = np.asarray(plan.model.faces, dtype=np.int32)
    clean = np.asarray(rasterize_masks(body.vertices, faces, plan.cameras, device=device), dtype=np.uint8)
    noise_rec = None
    masks = clean
    if plan.noise == "realistic":
        feet = 0.5 * (body.canonical_joints["left_ankle"] + body.canonical_joints["right_ankle"])
        masks, noise_rec = add_realistic_noise(clean, plan.cameras, plan.noise_rng, feet_xy=feet[:2],
                                               fp_camera=plan.fp_camera, device=device)
    elif plan.noise in PRESETS:
        masks, noise_rec = _preset_noise(plan, k, body, faces, clean, device)
    joints = {n: np.asarray(p, dtype=np.float64) for n, p in body.canonical_joints.items()}
    params = {
        "frame": k,
        "seed": plan.seed,
        "synth_version": SYNTH_VERSION,
        "pose_name": f["pose_name"],
        "motion": plan.motion,
        "shape": plan.shape.tolist(),
        "pose": np.asarray(f["pose"]).tolist(),
        "translation": np.asarray(f["translation"]).tolist(),
        **_jsonable(f["extra"]),
        "noise": {"kind": plan.noise, **(noise_rec or {})},
        "model": plan.info["model"],
        **({"body": plan.info["body"]} if "body" in plan.info else {}),
    }
    gt = GroundTruth(np.asarray(body.vertices, dtype=np.float64), faces, joints, params)
    return clean, masks, gt


def _preset_noise(plan: _Plan, k: int, body, faces, clean, device=None):
    """A preset's noisy masks of frame ``k`` and their record (what each preset needs rendered, rendered)."""
    kw = {}
    if plan.noise == "shadow":
        kw["feet_xy"] = (0.5 * (body.canonical_joints["left_ankle"] + body.canonical_joints["right_ankle"]))[:2]
    elif plan.noise in ("missing", "hands"):
        _, ids = rasterize_masks(body.vertices, faces, plan.cameras, return_triangle_ids=True, device=device)
        kw.update(triangle_ids=np.asarray(ids), face_joint=plan.face_joint, joint_names=list(plan.model.joint_names))
    elif plan.noise == "sync":
        i, j = plan.preset["camera"], k + plan.preset["offset"]
        f = plan.frames[j] if 0 <= j < len(plan.frames) else plan.extra_frames[j]
        other = plan.body.forward(f["pose"], f["translation"])
        kw["sync_mask"] = np.zeros_like(clean[i])
        m = np.asarray(rasterize_masks(other.vertices, faces, [plan.cameras[i]], device=device), dtype=np.uint8)[0]
        kw["sync_mask"][:m.shape[0], :m.shape[1]] = m
    masks, rec = add_preset_noise(plan.noise, clean, plan.cameras, plan.noise_rng, plan.preset, device=device, **kw)
    if plan.noise == "sync":
        rec["shown_frame"] = k + plan.preset["offset"]
    return masks, {**rec, **plan.info["preset"]}


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, np.ndarray)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


# --- noise: what background subtraction does to a silhouette ----------------------------------------------
def make_capture(seed: int = 0, cameras: int = 8, size: int = 1004, frames: int = 1, noise: str = "none",
                 motion: str = "static", device=None, *, pose: str | None = None, distortion: bool = False,
                 fps: float = FPS, model=None, body: str = "family", progress: bool = False) -> SynthCapture:
    """A synthetic capture in memory (see the module docstring).

    seed: non-negative int; cameras: 1-64; size: image width = height, 32-4096 pixels; frames: >= 1
    (``static`` repeats one pose; ``walk`` advances a gait cycle (1.1 s) at 1.2 m/s along the facing direction,
    ``fps`` frames a second (default 25: 4.8 cm a frame): a straight line up to 2 m, round a 1 m circle beyond,
    so the person stays inside the ring);
    noise: ``none`` | ``realistic`` | a preset of :data:`~warpfit.synth.noise.PRESETS` (``shadow``: a floor
    shadow of drawn size and darkness, one 3D floor region seen by every camera; ``wobble``: the outlines moved
    in and out by 2-4 px; ``holes``: 6-14 holes of 2.5-8 px; ``blobs``: 1-3 false blobs in one view;
    ``missing``: a limb or the torso gone in one or two views; ``hands``: hands and feet under-segmented in
    every view; ``sync``: one camera shows the frame 1-2 before or after (needs ``walk``); ``calib``: one
    camera's calibration off by 0.4-0.6 deg, its masks from the true camera), each on otherwise clean masks,
    pixel amounts at 1004 px scaled with ``size``; pose: one of :data:`~warpfit.body.poses.POSE_KINDS` or None
    (random); distortion: k1 = +-0.02 on some cameras; model: a loaded BodyModel (default: the packaged one);
    body: ``family`` (the model's body) or ``offfamily`` (the same body deformed beyond the PCA:
    :mod:`.bodies`); device: where the masks are rasterized (None = Warp's default).
    """
    plan = _plan(seed, cameras, size, frames, noise, motion, pose, distortion, model, fps, body)
    bar = _bar(len(plan.frames), progress)
    clean, masks, gts = [], [], []
    for k in range(len(plan.frames)):
        c, m, g = _render(plan, k, device)
        clean.append(c)
        masks.append(m)
        gts.append(g)
        bar.update(1)
    bar.close()
    return SynthCapture(plan.calibration or plan.cameras, list(range(len(plan.frames))), masks, clean, gts,
                        seed=plan.seed, noise=noise, motion=motion, info=plan.info,
                        true_cameras=plan.cameras if plan.calibration else None)


# keep the name COMMON.md announced
make_synthetic_capture = make_capture


def synthesize(out, cameras: int = 8, size: int = 1004, frames: int = 1, seed: int = 0, noise: str = "none",
               motion: str = "static", *, pose: str | None = None, distortion: bool = False, fps: float = FPS,
               device=None, model=None, body: str = "family", overwrite: bool = False,
               progress: bool = False) -> Path:
    """Write a synthetic capture folder (FORMATS.md, with ``gt/``) to ``out``; returns its Path.

    Arguments as :func:`make_capture`. Frames are rendered and written one at a time (memory stays at one
    frame); each frame's ``params.json`` is written last, and the calibration files after all frames.
    ``out`` must be absent or empty unless ``overwrite`` (then its masks/, gt/ and calibration files are
    replaced; nothing else there is touched).
    """
    plan = _plan(seed, cameras, size, frames, noise, motion, pose, distortion, model, fps, body)
    root = _prepare_folder(out, overwrite)
    bar = _bar(len(plan.frames) * len(plan.cameras), progress)
    for k in range(len(plan.frames)):
        _, masks, gt = _render(plan, k, device)
        _write_frame(root, plan.cameras, k, masks, gt, bar)
    bar.close()
    _write_calibration(root, plan.calibration or plan.cameras, np.array([0.0, 0.0, 1.0]))
    return root


# --- writing ---------------------------------------------------------------------------------------------
class _NoBar:
    def update(self, n=1):
        pass

    def close(self):
        pass


def _bar(total, progress):
    """A tqdm bar on stderr when ``progress`` and stderr is a terminal (tqdm imported only then)."""
    if not (progress and sys.stderr.isatty()):
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc="synth", unit="view", file=sys.stderr, leave=False)


def _prepare_folder(out, overwrite: bool) -> Path:

    root = Path(out)
    if root.exists() and not root.is_dir():
        raise InputError(f"output '{root}' exists and is not a folder")
    if root.is_dir() and any(root.iterdir()):
        if not overwrite:
            raise InputError(f"output folder '{root}' is not empty (choose a new folder or pass --overwrite)")
        for sub in ("masks", "gt"):
            if (root / sub).is_dir():
                shutil.rmtree(root / sub)
        for name in ("cameras.json", "intri.yml", "extri.yml"):
            if (root / name).is_file():
                (root / name).unlink()
    root.mkdir(parents=True, exist_ok=True)
    return root


def _write_png(path: Path, mask01: np.ndarray) -> None:


    ok, buf = cv2.imencode(".png", (np.asarray(mask01) > 0).astype(np.uint8) * 255)
    if not ok:
        raise InputError(f"{path}: PNG encoding failed")
    with atomic_write(path, "wb") as f:
        f.write(buf.tobytes())


def _write_frame(root: Path, cameras, k: int, masks, gt: GroundTruth, bar) -> None:

    name = f"{k:06d}"
    for i, cam in enumerate(cameras):
        _write_png(root / "masks" / cam.name / f"{name}.png", masks[i, :cam.height, :cam.width])
        bar.update(1)
    folder = root / "gt" / name
    write_ply(folder / "body.ply", gt.vertices, gt.faces)
    write_json(folder / "joints.json", {n: [float(x) for x in p] for n, p in gt.joints.items()})
    write_json(folder / "params.json", gt.params)  # last: marks the frame complete


def _write_calibration(root: Path, cameras, up) -> None:

    save_easymocap(root, cameras)
    save_cameras_json(root / "cameras.json", cameras, up=up)
