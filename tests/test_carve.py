"""Carve family: integral images, conservative carving vs a NumPy brute force, coarse-to-fine == dense,
analytic shapes, tolerance and degenerate inputs (empty mask, camera looking away, image border)."""

import warnings

import numpy as np
import pytest
from ref_carve import (box_mask, carve_reference, integral_image, masks_of, ring_cameras, sphere_mask)

from warpfit.capture.cameras import Camera, look_at
from warpfit.errors import InputError, ShapeError
from warpfit.ops import carve
from warpfit.ops.carve import VoxelGrid, integral_images, splat_points

SPHERE_C = np.array([0.03, -0.02, 0.05])
SPHERE_R = 0.5


def jittered_ring(n=6, size=64, seed=0):
    """Cameras at irregular positions, sizes and focal lengths: no exact pixel-boundary ties."""
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n + rng.uniform(-0.2, 0.2)
        eye = [2.7 * np.cos(a) + rng.uniform(-0.1, 0.1), 2.7 * np.sin(a), rng.uniform(-0.6, 0.8)]
        w = size + int(rng.integers(0, 9))
        h = size + int(rng.integers(0, 9))
        target = rng.uniform(-0.05, 0.05, 3)
        cam = look_at(f"c{i}", eye, target, width=w, height=h, focal=rng.uniform(1.3, 1.9) * size)
        if i % 2:  # some lens distortion on every other camera
            cam = Camera(cam.name, w, h, cam.K, cam.R, cam.t, dist=[0.05, -0.01, 0.001, -0.001, 0.0])
        cams.append(cam)
    return cams


def blob_masks(cams, rng):
    """Sphere silhouettes with random pixel noise (holes and specks) so the test covers odd masks."""
    out = []
    for c in cams:
        m = sphere_mask(c, SPHERE_C, SPHERE_R)
        noise = rng.random(m.shape)
        m = np.where(noise < 0.03, 1 - m, m).astype(np.uint8)
        out.append(m)
    return out


# --------------------------------------------------------------------------------------- integral images


@pytest.mark.parametrize("shape", [(1, 1, 1), (2, 7, 5), (3, 33, 17), (1, 3, 64), (2, 9, 97)])  # 32-px row segments
@pytest.mark.parametrize("segment", [None, 1, 8, 32])
def test_integral_images_match_numpy(device, rng, shape, segment):
    masks = (rng.random(shape) < 0.4).astype(np.uint8)
    sat = integral_images(masks, device=device, segment=segment).numpy()
    for k in range(shape[0]):
        np.testing.assert_array_equal(sat[k], integral_image(masks[k]))


def test_integral_images_count_nonzero_not_value(device):
    masks = np.zeros((1, 4, 4), np.uint8)
    masks[0, 1, 2] = 255
    sat = integral_images(masks, device=device).numpy()
    assert sat[0, -1, -1] == 1


# --------------------------------------------------------------------------------------- vs reference


@pytest.mark.parametrize("tolerance", [0, 1])
@pytest.mark.parametrize("coarse_to_fine", [False, True])
@pytest.mark.parametrize("conservative", [True, False])
def test_carve_matches_bruteforce(device, rng, tolerance, coarse_to_fine, conservative):
    cams = jittered_ring()
    masks = blob_masks(cams, rng)
    bounds = np.array([[-0.71, -0.66, -0.63], [0.69, 0.73, 0.67]])
    g = carve(masks, cams, bounds=bounds, resolution=24, tolerance=tolerance, coarse_to_fine=coarse_to_fine,
              device=device, conservative=conservative)
    padded = np.zeros((len(cams), max(c.height for c in cams), max(c.width for c in cams)), np.uint8)
    for i, m in enumerate(masks):
        padded[i, : m.shape[0], : m.shape[1]] = m
    ref = carve_reference(padded, cams, g.origin, g.voxel_size, g.dims, tolerance=tolerance,
                          centre_only=not conservative)
    assert g.occupancy.shape == (g.dims[2], g.dims[1], g.dims[0])
    assert 0 < ref.sum() < ref.size  # a meaningful case: some carved, some kept
    np.testing.assert_array_equal(g.occupancy, ref)


def test_centre_only_matches_bruteforce(device, rng):
    from warpfit.capture.cameras import camera_args
    from warpfit.runtime import warp

    wp = warp()
    cams = jittered_ring(seed=3)
    masks = blob_masks(cams, rng)
    padded = np.zeros((len(cams), max(c.height for c in cams), max(c.width for c in cams)), np.uint8)
    for i, m in enumerate(masks):
        padded[i, : m.shape[0], : m.shape[1]] = m
    g = VoxelGrid.from_bounds([-0.7, -0.7, -0.6], [0.7, 0.7, 0.7], 20)
    from warpfit.ops.carve import carve_voxels

    sat = integral_images(masks, cams, device)
    active = wp.array(np.ones(len(cams), np.int32), dtype=wp.int32, device=device)
    occ = carve_voxels(camera_args(cams, device), active, sat, g, centre_only=True).numpy()
    ref = carve_reference(padded, cams, g.origin, g.voxel_size, g.dims, centre_only=True)
    assert 0 < ref.sum() < ref.size
    np.testing.assert_array_equal(occ, ref)
    # the conservative test keeps a superset of the centre test
    cons = carve_reference(padded, cams, g.origin, g.voxel_size, g.dims)
    assert np.all(cons >= occ) and cons.sum() > occ.sum()


@pytest.mark.parametrize("conservative", [True, False])
def test_coarse_to_fine_equals_dense_auto_bounds(device, conservative):
    cams = ring_cameras(8, size=96, height=0.4)
    masks = masks_of(cams, lambda c: sphere_mask(c, SPHERE_C, SPHERE_R) | box_mask(c, [0.2, -0.1, -0.6], [0.8, 0.1, -0.3]))
    a = carve(masks, cams, resolution=48, device=device, conservative=conservative)
    b = carve(masks, cams, resolution=48, coarse_to_fine=False, device=device, conservative=conservative)
    np.testing.assert_allclose(a.origin, b.origin)
    np.testing.assert_array_equal(a.occupancy, b.occupancy)
    assert a.occupancy.sum() > 0


# --------------------------------------------------------------------------------------- analytic shapes


def _inside_points(kind, n, rng, shrink=0.02):
    """Random points inside the shape shrunk by ``shrink`` metres: the ray-cast masks mark pixels by their
    centres, so they may miss the outermost half pixel (~1 cm at 3 m here) of the true silhouette."""
    if kind == "sphere":
        p = rng.normal(size=(n, 3))
        p *= ((SPHERE_R - shrink) * rng.random(n) ** (1 / 3) / np.linalg.norm(p, axis=1))[:, None]
        return p + SPHERE_C
    lo, hi = np.array([-0.3, -0.2, -0.4]) + shrink, np.array([0.35, 0.25, 0.45]) - shrink
    return lo + rng.random((n, 3)) * (hi - lo)


def _occupied_at(g, pts):
    idx = np.round((pts - g.origin) / g.voxel_size).astype(int)
    nz, ny, nx = g.occupancy.shape
    ok = (idx >= 0).all(1) & (idx[:, 0] < nx) & (idx[:, 1] < ny) & (idx[:, 2] < nz)
    out = np.zeros(len(pts), bool)
    out[ok] = g.occupancy[idx[ok, 2], idx[ok, 1], idx[ok, 0]] != 0
    return out


@pytest.mark.parametrize("kind", ["sphere", "box"])
def test_hull_contains_shape_and_volume_bound(device, rng, kind):
    """The conservative hull contains the shape; its volume is >= the shape's and <= 1.5x (8 views on a
    ring 30 degrees above and below the equator; the 8-view visual hull of a sphere is ~1.1x, of a box
    ~1.2x, plus a one-voxel conservative shell at 48^3)."""
    cams = ring_cameras(8, size=128, height=0.0, tilt=1.5)
    lo, hi = np.array([-0.3, -0.2, -0.4]), np.array([0.35, 0.25, 0.45])
    if kind == "sphere":
        masks = masks_of(cams, lambda c: sphere_mask(c, SPHERE_C, SPHERE_R))
        vol = 4 / 3 * np.pi * SPHERE_R**3
    else:
        masks = masks_of(cams, lambda c: box_mask(c, lo, hi))
        vol = float(np.prod(hi - lo))
    g = carve(masks, cams, resolution=48, device=device)
    pts = _inside_points(kind, 4000, rng)
    assert _occupied_at(g, pts).all()
    assert vol <= g.volume <= 1.5 * vol, (g.volume, vol)


def test_tolerance_keeps_part_missing_in_one_camera(device):
    cams = ring_cameras(8, size=96, tilt=1.0)
    masks = masks_of(cams, lambda c: sphere_mask(c, SPHERE_C, SPHERE_R))
    full = carve(masks, cams, resolution=40, device=device)
    bad = masks.copy()
    bad[2, :, : bad.shape[2] // 2] = 0  # half the silhouette lost in one camera
    strict = carve(bad, cams, bounds=full.bounds, resolution=40, device=device)
    tol = carve(bad, cams, bounds=full.bounds, resolution=40, tolerance=1, device=device)
    assert strict.volume < 0.8 * full.volume  # tolerance 0: the bad camera carves half away
    assert np.all(tol.occupancy >= full.occupancy)  # tolerance 1 recovers the whole tolerance-0 hull
    assert tol.volume >= full.volume


# --------------------------------------------------------------------------------------- degenerate inputs


def _scene(n=6, size=80):
    cams = ring_cameras(n, size=size, tilt=1.0)
    return cams, masks_of(cams, lambda c: sphere_mask(c, SPHERE_C, SPHERE_R))


def test_empty_mask_camera_is_skipped(device):
    cams, masks = _scene()
    bounds = [[-0.8] * 3, [0.8] * 3]
    ref = carve(masks, cams, bounds=bounds, resolution=24, device=device, exclude=("cam03",))
    masks[3] = 0
    with pytest.warns(UserWarning, match="cam03"):
        g = carve(masks, cams, bounds=bounds, resolution=24, device=device)
    assert g.skipped == ["cam03"]
    np.testing.assert_array_equal(g.occupancy, ref.occupancy)
    assert g.occupancy.sum() > 0


def test_all_masks_empty_is_an_error(device):
    cams, masks = _scene()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(InputError, match="every mask is empty"):
            carve(np.zeros_like(masks), cams, device=device)


def test_camera_looking_away_does_not_carve(device):
    cams, masks = _scene()
    away = look_at("away", [0.0, -3.0, 0.2], [0.0, -6.0, 0.2], width=80, height=80, focal=120)
    bounds = [[-0.8] * 3, [0.8] * 3]
    ref = carve(masks, cams, bounds=bounds, resolution=24, device=device)
    m2 = np.concatenate([masks, np.ones((1, 80, 80), np.uint8)])  # a silhouette somewhere else
    m2[-1, :40] = 0  # (and empty pixels that would carve anything it could see)
    g = carve(m2, cams + [away], bounds=bounds, resolution=24, device=device)
    np.testing.assert_array_equal(g.occupancy, ref.occupancy)


def test_person_cut_by_image_border_is_kept(device, rng):
    """A zoomed camera sees only the upper half of the sphere: the lower half must survive."""
    cams, masks = _scene()
    zoom = look_at("zoom", [0.0, -2.0, 0.8], [0.0, 0.0, 0.8], width=100, height=100, focal=120)
    zm = sphere_mask(zoom, SPHERE_C, SPHERE_R)
    assert zm[-1].any() and zm.sum() > 0  # the silhouette touches the bottom border
    g = carve(list(masks) + [zm], cams + [zoom],  # a list: cameras of different sizes
              bounds=[[-0.8] * 3, [0.8] * 3], resolution=32,
              device=device)
    pts = _inside_points("sphere", 3000, rng)
    assert _occupied_at(g, pts).all()
    # the zoomed camera still carves what it sees: the grid is smaller than without its silhouette cone
    g0 = carve(masks, cams, bounds=[[-0.8] * 3, [0.8] * 3], resolution=32, device=device)
    assert g.volume <= g0.volume


# --------------------------------------------------------------------------------------- API and errors


def test_voxel_grid_geometry():
    g = VoxelGrid.from_bounds([0.0, 0.0, 0.0], [1.0, 0.5, 0.26], 10, multiple=4)
    assert g.dims == (12, 8, 4) and g.voxel_size == pytest.approx(0.1)
    np.testing.assert_allclose(g.bounds[0], [0, 0, 0])
    np.testing.assert_allclose(g.bounds[1], [1.2, 0.8, 0.4])
    g.occupancy[1, 2, 3] = 1
    np.testing.assert_allclose(g.centers(), [[0.35, 0.25, 0.15]])
    np.testing.assert_allclose(g.occupied_bounds(), [[0.3, 0.2, 0.1], [0.4, 0.3, 0.2]])
    assert g.volume == pytest.approx(1e-3)
    a = g.arg()
    assert tuple(a.dims) == (12, 8, 4)


def test_input_errors(device):
    cams, masks = _scene(n=3, size=40)
    with pytest.raises(ShapeError, match="3 cameras"):
        carve(masks[:2], cams, device=device)
    with pytest.raises(ShapeError, match="masks are"):
        carve(masks[:, :30], cams, device=device)
    with pytest.raises(ShapeError, match="its mask is"):
        carve([masks[0], masks[1], masks[2][:, :30]], cams, device=device)
    with pytest.raises(InputError, match="tolerance"):
        carve(masks, cams, tolerance=-1, device=device)
    with pytest.raises(InputError, match="resolution"):
        carve(masks, cams, resolution=0, device=device)
    with pytest.raises(InputError, match="bounds"):
        carve(masks, cams, bounds=[[0, 0, 0], [0, 1, 1]], device=device)
    with pytest.raises(ShapeError):
        carve(masks[0], cams, device=device)


def test_splat_points_matches_projection(device, rng):
    cam = look_at("s", [2.0, 0.3, 0.5], [0, 0, 0], width=50, height=40, focal=60)
    pts = rng.uniform(-0.5, 0.5, (300, 3))
    img = splat_points(pts, cam, device=device)
    uv, z = cam.project(pts)
    ref = np.zeros((40, 50), np.uint8)
    u = np.floor(uv[:, 0] + 0.5).astype(int)
    v = np.floor(uv[:, 1] + 0.5).astype(int)
    ok = (z > cam.near) & (u >= 0) & (v >= 0) & (u < 50) & (v < 40)
    ref[v[ok], u[ok]] = 1
    assert ok.sum() > 100
    np.testing.assert_array_equal(img, ref)


# --------------------------------------------------------------------------------------- synthetic captures


@pytest.fixture(scope="module")
def synth_capture(synth_device):
    synth = pytest.importorskip("warpfit.synth")
    return synth.make_capture(seed=1, cameras=8, size=200, frames=1, device=synth_device)


@pytest.mark.parametrize("conservative", [True, False])
def test_synth_body_inside_hull(device, synth_capture, conservative):
    """8 synthetic cameras at 200 px, 96 voxels on the long axis: >= 99.5% of the ground-truth surface vertices
    off the hands lie in the hull within one voxel (fingers 1-2 px wide here are thinner than a voxel, and the
    classic centre test may carve a spread hand away: 96.6 % of all vertices on seed 1), >= 95 % of all; the
    classic (centre) hull is <= 1.3x the body's volume (measured 1.10-1.16x; the conservative one is 1.6-1.8x at
    this low image resolution, 1.3-1.4x at 1004 px / 256^3)."""
    from warpfit.body.model import BodyModel
    from scipy import ndimage

    from warpfit.hull.carve import signed_volume

    cap = synth_capture
    gt = cap.gt[0]
    g = carve(cap.masks[0], cap.cameras, resolution=96, device=device, conservative=conservative)
    near = ndimage.binary_dilation(g.occupancy, np.ones((3, 3, 3), bool))
    idx = np.round((gt.vertices - g.origin) / g.voxel_size).astype(int)
    assert np.all(idx >= 0) and np.all(idx < np.array(g.dims))  # the automatic bounds hold the body
    inside = near[idx[:, 2], idx[:, 1], idx[:, 0]]
    model = BodyModel.load()
    dominant = model.skin_indices[np.arange(len(inside)), np.argmax(model.skin_weights, axis=1)]
    hand = np.isin(dominant, [model.joint_index("left_wrist"), model.joint_index("right_wrist")])
    body = signed_volume(gt.vertices, gt.faces.astype(np.int64))
    assert inside[~hand].mean() >= 0.995 and inside.mean() >= 0.95
    assert g.volume >= body
    if conservative:
        assert g.occupancy[idx[:, 2], idx[:, 1], idx[:, 0]].mean() >= 0.99  # even without the one-voxel slack
        assert g.volume <= 2.0 * body
    else:
        assert g.volume <= 1.3 * body
