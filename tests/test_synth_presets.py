"""The harder synthetic noise presets: each one's effect present in the masks (or the calibration), and absent with
noise="none"."""

from __future__ import annotations


import numpy as np
import pytest

from ref_synth import read_cameras_json
from synth_cases import SIZE, _iou, _read_mask, _tree_hashes, model  # noqa: F401


# --- the harder noise presets: each one's effect present, and absent with noise="none" -----------------------
PRESET_SIZE = 160


def _preset_capture(model, noise, seed=3, like=None, **kw):
    """A small capture with ``noise``, framed as preset ``like`` (default: ``noise``) needs (sync: a walk)."""
    from warpfit.synth import make_capture

    walk = (like or noise) == "sync"
    args = dict(cameras=4, size=PRESET_SIZE, frames=3 if walk else 1, motion="walk" if walk else "static",
                device="cpu", model=model)
    return make_capture(seed=seed, noise=noise, **{**args, **kw})


def _changes(cap, k=0):
    """Per view: (pixels added, pixels removed) against the clean masks of frame k."""
    return [(np.asarray(m, bool) & ~np.asarray(c, bool), ~np.asarray(m, bool) & np.asarray(c, bool))
            for m, c in zip(cap.masks[k], cap.clean_masks[k])]


def _shadow_present(cap, draw=None):
    """Pixels added below the knees in every view, and a slab carved on the floor beyond the feet."""
    from warpfit.capture.views import Views
    from warpfit.hull.visual_hull import carve_hull

    for (add, rem), clean in zip(_changes(cap), cap.clean_masks[0]):
        ys = np.nonzero(clean)[0]
        if add.sum() < 20 or rem.any() or np.median(np.nonzero(add)[0]) < ys.min() + 0.75 * (ys.max() - ys.min()):
            return False

    def floor_area(masks):
        _, v, _ = carve_hull(Views(tuple(cap.cameras), masks), resolution=48, tolerance=0, min_views=None,
                             device="cpu")
        low = v[v[:, 2] < 0.03]
        return 0.0 if len(low) < 3 else float(np.prod(np.ptp(low[:, :2], axis=0)))

    return floor_area(cap.masks[0]) > 1.5 * floor_area(cap.clean_masks[0]) + 0.01


def _wobble_present(cap):
    """Every view's outline moved both ways, within a few pixels of the clean outline only."""
    import cv2

    for (add, rem), clean in zip(_changes(cap), cap.clean_masks[0]):
        band = cv2.dilate(clean, np.ones((25, 25), np.uint8)) & ~cv2.erode(clean, np.ones((25, 25), np.uint8))
        if add.sum() < 20 or rem.sum() < 20 or ((add | rem) & ~band.astype(bool)).any():
            return False
    return True


def _holes_present(cap):
    """Every view loses pixels inside the person (its outline kept), none added."""
    import cv2

    for (add, rem), clean in zip(_changes(cap), cap.clean_masks[0]):
        inner = cv2.erode(clean, np.ones((3, 3), np.uint8)).astype(bool)
        if add.any() or rem.sum() < 5 or (rem & ~inner).any():
            return False
    return True


def _blobs_present(cap):
    """One view only gains pixels, apart from the person."""
    import cv2

    changed = [i for i, (a, r) in enumerate(_changes(cap)) if a.any() or r.any()]
    if len(changed) != 1:
        return False
    (add, rem), clean = _changes(cap)[changed[0]], cap.clean_masks[0][changed[0]]
    near = cv2.dilate(clean, np.ones((5, 5), np.uint8)).astype(bool)
    return (not rem.any() and add.sum() > 0.01 * clean.sum() and not (add & near).any()
            and cap.cameras[changed[0]].name == cap.info["preset"]["camera"])


def _missing_present(cap):
    """One or two views lose a large part of the person (the ones recorded), the rest are untouched."""
    ch = _changes(cap)
    changed = [cap.cameras[i].name for i, (a, r) in enumerate(ch) if a.any() or r.any()]
    lost = [r.sum() / max(c.sum(), 1) for (a, r), c in zip(ch, cap.clean_masks[0]) if r.any()]
    return (1 <= len(changed) <= 2 and changed == cap.info["preset"]["cameras"]
            and not any(a.any() for a, _ in ch) and max(lost, default=0) > 0.02)


def _hands_present(cap):
    """Every view loses pixels, all of them near a wrist or ankle, none added."""
    j = cap.gt[0].joints
    ends = np.array([j[n] for n in ("left_wrist", "right_wrist", "left_ankle", "right_ankle")])
    for i, ((add, rem), clean) in enumerate(zip(_changes(cap), cap.clean_masks[0])):
        if add.any() or rem.sum() < 5:
            return False
        ys = np.nonzero(clean)[0]
        uv, _ = cap.cameras[i].project(ends)
        py, px = np.nonzero(rem)
        d = np.min(np.hypot(px[:, None] - uv[None, :, 0], py[:, None] - uv[None, :, 1]), axis=1)
        if d.max() > 0.15 * (ys.max() - ys.min()):
            return False
    return True


def _sync_present(cap):
    """Some camera's masks are another frame's clean masks (1-2 frames off, wherever that frame is in the
    sequence) and differ from its own; every other camera's are clean."""
    n = len(cap.frames)
    for i in range(len(cap.cameras)):
        rest_clean = all(np.array_equal(np.delete(cap.masks[k], i, 0), np.delete(cap.clean_masks[k], i, 0))
                         for k in cap.frames)
        for off in (-2, -1, 1, 2):
            shown = [k for k in cap.frames if 0 <= k + off < n]
            if (rest_clean and shown
                    and all(np.array_equal(cap.masks[k][i], cap.clean_masks[k + off][i]) for k in shown)
                    and all(not np.array_equal(cap.masks[k][i], cap.clean_masks[k][i]) for k in cap.frames)):
                return True
    return False


def _calib_present(cap):
    """One returned camera turned by ~0.5 deg about its centre; every mask from the true cameras."""
    import cv2

    from warpfit.ops import rasterize_masks

    true = cap.true_cameras or cap.cameras
    off = [i for i, (a, b) in enumerate(zip(cap.cameras, true)) if not np.array_equal(a.R, b.R)]
    if len(off) != 1:
        return False
    i = off[0]
    angle = np.degrees(np.linalg.norm(cv2.Rodrigues(cap.cameras[i].R @ true[i].R.T)[0]))
    g = cap.gt[0]
    rendered_true = rasterize_masks(g.vertices, g.faces, [true[i]], device="cpu")[0]
    rendered_written = rasterize_masks(g.vertices, g.faces, [cap.cameras[i]], device="cpu")[0]
    return (0.4 <= angle <= 0.6 and np.allclose(cap.cameras[i].center, true[i].center)
            and np.array_equal(cap.masks[0], cap.clean_masks[0])
            and np.array_equal(cap.masks[0][i], rendered_true) and not np.array_equal(rendered_written, rendered_true))


PRESET_CHECKS = {"shadow": _shadow_present, "wobble": _wobble_present, "holes": _holes_present,
                 "blobs": _blobs_present, "missing": _missing_present, "hands": _hands_present,
                 "sync": _sync_present, "calib": _calib_present}


def test_every_preset_has_its_check():
    from warpfit.synth.noise import PRESETS

    assert sorted(PRESET_CHECKS) == sorted(PRESETS)


@pytest.mark.parametrize("noise", sorted(PRESET_CHECKS))
def test_preset_effect_is_present_and_absent_without_noise(model, noise):
    cap = _preset_capture(model, noise)
    assert cap.noise == noise and cap.gt[0].params["noise"]["kind"] == noise
    assert PRESET_CHECKS[noise](cap), f"{noise}: its effect is missing"
    # negative control: the same seed without noise (the same body and cameras) shows none of it
    clean = _preset_capture(model, "none", like=noise)
    assert not PRESET_CHECKS[noise](clean), f"{noise}: the check passes on clean masks"


@pytest.mark.parametrize("noise", sorted(PRESET_CHECKS))
def test_preset_is_reproducible_from_the_seed(model, noise):
    a, b = _preset_capture(model, noise, seed=6), _preset_capture(model, noise, seed=6)
    c = _preset_capture(model, noise, seed=7)
    for k in a.frames:
        np.testing.assert_array_equal(a.masks[k], b.masks[k])
    assert a.info == b.info and a.gt[0].params["noise"] == b.gt[0].params["noise"]
    assert a.info["preset"] != c.info["preset"] or any(not np.array_equal(x, y) for x, y in zip(a.masks, c.masks))
    clean = _preset_capture(model, "none", seed=6, like=noise)  # the body and (true) cameras of noise="none"
    np.testing.assert_array_equal(a.clean_masks[0], clean.clean_masks[0])


def test_preset_amounts_scale_with_the_image_size(model):
    """The wobble band (changed pixels per outline pixel) doubles with the image size."""
    import cv2

    def band(size):
        cap = _preset_capture(model, "wobble", size=size)
        changed = sum(int((a | r).sum()) for a, r in _changes(cap))
        outline = sum(int((c ^ cv2.erode(c, np.ones((3, 3), np.uint8))).sum()) for c in cap.clean_masks[0])
        return changed / outline

    assert 1.5 < band(800) / band(400) < 2.6  # sizes where the wobble spans whole pixels


def test_calib_preset_writes_the_perturbed_calibration(model, tmp_path):
    from warpfit.synth import synthesize

    out = synthesize(tmp_path / "cap", cameras=3, size=96, seed=2, noise="calib", device="cpu", model=model)
    written = read_cameras_json(out / "cameras.json")
    cap = _preset_capture(model, "calib", seed=2, cameras=3, size=96)
    for cam in cap.cameras:  # the written calibration is the returned one, off in one camera
        np.testing.assert_allclose(written[cam.name]["R"], cam.R, atol=1e-9)
    assert sum(not np.allclose(written[c.name]["R"], c.R, atol=1e-6) for c in cap.true_cameras) == 1


def test_sync_preset_needs_a_walk():
    from warpfit.errors import InputError
    from warpfit.synth import make_capture

    with pytest.raises(InputError, match="sync"):
        make_capture(noise="sync", cameras=2, size=64)
