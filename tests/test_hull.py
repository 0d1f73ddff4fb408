"""Visual-hull meshes (marching cubes on the carved grid), PLY output and frame specs."""

import os

import numpy as np
import pytest
from ref_carve import masks_of, ring_cameras, sphere_mask

from warpfit.errors import InputError
from warpfit.capture.frames import parse_frames
from warpfit.hull.carve import hull_mesh, marching_cubes_grid, signed_volume, write_mesh_ply
from warpfit.ops.carve import VoxelGrid, carve

try:
    import trimesh
except ImportError:  # the GPU machine has no trimesh: only the marching-cubes tests run there
    trimesh = None
needs_trimesh = pytest.mark.skipif(trimesh is None, reason="trimesh is not installed")


def _ball_grid(n=24, r=0.4, centre=(0.0, 0.0, 0.0), h=0.05, origin=(-0.6, -0.6, -0.6)):
    g = VoxelGrid(np.zeros((n, n, n), np.uint8), np.asarray(origin, float), h)
    c = g.centers(occupied=False)
    inside = np.linalg.norm(c - np.asarray(centre), axis=1) <= r
    g.occupancy = inside.reshape(n, n, n).astype(np.uint8)
    return g


def _edge_counts(f):
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    directed = np.unique(e, axis=0, return_counts=True)[1]
    undirected = np.unique(np.sort(e, axis=1), axis=0, return_counts=True)[1]
    return directed, undirected


@pytest.mark.parametrize("kind", ["ball", "block", "two"])
def test_marching_cubes_closed_oriented_volume(device, kind):
    """No trimesh needed: every edge in exactly two faces, once per direction; volume vs voxels."""
    if kind == "ball":
        g = _ball_grid()
    elif kind == "block":
        g = VoxelGrid(np.ones((5, 6, 7), np.uint8), np.array([1.0, 2.0, 3.0]), 0.1)
    else:
        g = _ball_grid(n=20, r=0.3)
        g.occupancy[2:4, 2:4, 2:4] = 1  # a separate piece in a corner
    v, f = marching_cubes_grid(g, device=device)
    directed, undirected = _edge_counts(f)
    assert np.all(undirected == 2) and np.all(directed == 1)
    vol = signed_volume(v, f)
    assert 0.85 * g.volume < vol <= g.volume * (1 + 1e-5)
    assert np.all(v.min(0) >= g.bounds[0] - 1e-5) and np.all(v.max(0) <= g.bounds[1] + 1e-5)


@needs_trimesh
def test_mesh_is_closed_and_matches_voxel_volume(device):
    g = _ball_grid()
    m = hull_mesh(g, device=device)
    assert m.is_watertight
    assert m.volume > 0  # outward normals
    # marching cubes at 0.5 cuts the voxel staircase corners: within 10% of the voxel volume
    assert abs(m.volume - g.volume) < 0.1 * g.volume
    lo, hi = g.occupied_bounds()
    assert np.all(m.bounds[0] >= lo - 1e-6) and np.all(m.bounds[1] <= hi + 1e-6)


@needs_trimesh
def test_mesh_closed_when_occupancy_touches_grid_border(device):
    g = VoxelGrid(np.ones((5, 6, 7), np.uint8), np.array([1.0, 2.0, 3.0]), 0.1)
    m = hull_mesh(g, device=device)
    assert m.is_watertight
    # the 0.5 iso-surface of the padded block sits half a voxel outside the voxel centres (= voxel faces)
    np.testing.assert_allclose(m.bounds, g.bounds, atol=1e-5)
    assert 0.85 * g.volume < m.volume <= g.volume * (1 + 1e-5)  # edges and corners chamfered only


@needs_trimesh
def test_largest_component_and_smoothing(device):
    g = _ball_grid(n=32, r=0.3, centre=(-0.2, 0.0, 0.0), origin=(-0.8, -0.8, -0.8))
    small = _ball_grid(n=32, r=0.15, centre=(0.55, 0.0, 0.0), origin=(-0.8, -0.8, -0.8))
    g.occupancy = g.occupancy | small.occupancy
    both = hull_mesh(g, largest_component=False, device=device)
    big = hull_mesh(g, device=device)
    assert len(both.split(only_watertight=False)) == 2
    assert big.bounds[1][0] < 0.2  # the small ball at x = 0.55 is gone
    smooth = hull_mesh(g, smooth=10, device=device)
    assert smooth.is_watertight
    assert abs(smooth.volume - big.volume) < 0.05 * big.volume  # Taubin keeps the volume


def test_empty_grid_is_an_error(device):
    g = VoxelGrid(np.zeros((4, 4, 4), np.uint8), np.zeros(3), 0.1)
    with pytest.raises(InputError, match="empty"):
        hull_mesh(g, device=device)


@needs_trimesh
def test_carved_sphere_mesh_and_ply_roundtrip(device, tmp_path):
    cams = ring_cameras(8, size=96, tilt=1.0)
    masks = masks_of(cams, lambda c: sphere_mask(c, (0, 0, 0), 0.5))
    g = carve(masks, cams, resolution=40, device=device)
    m = hull_mesh(g, device=device)
    assert m.is_watertight
    assert 4 / 3 * np.pi * 0.125 * 0.95 < m.volume < 1.5 * 4 / 3 * np.pi * 0.125
    path = tmp_path / "f" / "visual_hull.ply"
    write_mesh_ply(str(path), m)
    back = trimesh.load(str(path), process=False)
    np.testing.assert_allclose(np.asarray(back.vertices), np.asarray(m.vertices), atol=1e-5)
    assert not [p for p in os.listdir(path.parent) if p.startswith(".tmp-")]


@pytest.mark.parametrize("spec, want", [
    (None, [0, 1, 2, 3, 5, 8]), ("3", [3]), ("0:3", [0, 1, 2]), ("0,2,5", [0, 2, 5]), ("2:", [2, 3, 5, 8]),
    (":2", [0, 1]), ("0:9:4", [0, 8]), ("1:3, 8", [1, 2, 8]), ("all", [0, 1, 2, 3, 5, 8]),
])
def test_parse_frames(spec, want):
    assert parse_frames(spec, [8, 0, 1, 2, 3, 5]) == want


@pytest.mark.parametrize("spec", ["x", "4", "1:2:0", "1:2:3:4", "6:8"])
def test_parse_frames_errors(spec):
    with pytest.raises(InputError, match="frames"):
        parse_frames(spec, [0, 1, 2, 3, 5, 8])


@needs_trimesh
def test_cli_hull_writes_ply(device, tmp_path):
    pytest.importorskip("warpfit.capture.folder")
    from ref_carve import write_capture

    from warpfit.cli import main

    cams = ring_cameras(6, size=64, tilt=1.0)
    masks = masks_of(cams, lambda c: sphere_mask(c, (0, 0, 0), 0.5))
    cap = write_capture(str(tmp_path / "cap"), cams, masks, frames=(0, 1, 2))
    out = tmp_path / "out"
    assert main(["hull", cap, "--out", str(out), "--frames", "0,2", "--resolution", "32", "--device", device]) == 0
    assert sorted(os.listdir(out)) == ["000000", "000002"]
    m = trimesh.load(str(out / "000002" / "visual_hull.ply"))
    assert m.is_watertight and abs(m.volume - 4 / 3 * np.pi * 0.125) < 0.5 * 4 / 3 * np.pi * 0.125
    assert main(["hull", cap, "--out", str(out), "--frames", "5"]) == 2


def _clean_masks_reference(masks, max_hole=0.005, min_blob=0.05):
    """warpfit.capture.masks.clean_masks written plainly: SciPy labels over the whole image."""
    from scipy import ndimage

    m = np.asarray(masks) != 0
    out = np.zeros(m.shape, np.uint8)
    for k in range(m.shape[0]):
        fg = m[k]
        area = int(fg.sum())
        if area == 0:
            continue
        lab, n = ndimage.label(fg, structure=np.ones((3, 3), bool))
        if n > 1:
            sizes = np.bincount(lab.ravel())[1:]
            fg = np.isin(lab, np.flatnonzero(sizes >= min_blob * sizes.max()) + 1)
        bg, nb = ndimage.label(~fg)  # 4-connected
        if nb > 1:
            sizes = np.bincount(bg.ravel())
            border = np.unique(np.concatenate([bg[0], bg[-1], bg[:, 0], bg[:, -1]]))
            small = sizes <= max_hole * area
            small[0] = False
            small[border] = False
            fg = fg | small[bg]
        out[k] = fg
    return out


def test_clean_masks_fills_holes_and_drops_specks():
    from warpfit.capture.masks import clean_masks

    m = np.zeros((5, 40, 50), np.uint8)
    m[0, 5:35, 10:40] = 1
    m[0, 20, 20] = 0  # a one-pixel hole: filled
    m[0, 12:30, 25:32] = 0  # a gap as large as a limb's: kept
    m[0, 37, 45] = 1  # a speck: dropped
    m[1, 10:30, 10:30] = 1  # a square whose box edges are all person: its one background region is a hole
    m[1, 20, 21] = 0
    m[2] = 1  # full
    m[2, 0, 7] = 0  # a notch on the image border is no hole
    m[2, 20, 25] = 0
    m[4, 0:6, 0:6] = 1  # touching the border, with a speck far off
    m[4, 39, 49] = 1
    got = clean_masks(m, max_hole=0.005, min_blob=0.05)
    want = m.copy()
    want[0, 20, 20] = 1
    want[0, 37, 45] = 0
    want[1, 20, 21] = 1
    want[2, 20, 25] = 1
    want[4, 39, 49] = 0
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got, _clean_masks_reference(m))


@pytest.mark.parametrize("seed", range(6))
def test_clean_masks_equals_the_whole_image_reference(seed):
    # random blobs, holes and specks, some touching the image border, 8- vs 4-connectivity on diagonals
    from scipy import ndimage

    from warpfit.capture.masks import clean_masks

    rng = np.random.default_rng(seed)
    m = ndimage.gaussian_filter(rng.random((4, 61, 47)), 2.0) > 0.5 + 0.02 * rng.standard_normal()
    m |= rng.random(m.shape) < 0.004
    m &= rng.random(m.shape) > 0.01
    m[0] = False
    for hole, blob in ((0.005, 0.05), (0.05, 0.3), (0.2, 0.01)):
        np.testing.assert_array_equal(clean_masks(m, max_hole=hole, min_blob=blob),
                                      _clean_masks_reference(m, hole, blob))


def test_restore_missing_parts_puts_back_what_one_view_lost(device):
    """An 'arm' one camera's segmentation lost: carved away without tolerance, put back from the other seven;
    clean masks and a piece too small to be a part are left as they are; fewer than 6 cameras restore nothing;
    carve_hull restores only when asked (option hull_restore)."""
    from ref_carve import box_mask

    from warpfit.capture.views import Views
    from warpfit.hull.visual_hull import carve_hull, restore_missing_parts

    cams = ring_cameras(8, size=96, focal=150.0)
    torso, arm = ((-0.15, -0.1, -0.5), (0.15, 0.1, 0.5)), ((0.15, -0.05, 0.2), (0.55, 0.05, 0.3))
    clean = masks_of(cams, lambda c: box_mask(c, *torso) | box_mask(c, *arm)).astype(np.uint8)
    lost = clean.copy()
    lost[2] = box_mask(cams[2], *torso)  # camera 2 looks along the arm's side: it lost the whole arm

    def arm_voxels(g):
        c = g.centers()
        return int(np.all((c > np.add(arm[0], [0.05, 0, 0])) & (c < arm[1]), axis=1).sum())

    kw = dict(resolution=48, min_views=7, device=device)
    g_clean = carve(clean, cams, resolution=48, min_views=7, device=device)
    assert restore_missing_parts(g_clean, Views(cams, clean), **kw) is g_clean
    g_lost = carve(lost, cams, resolution=48, min_views=7, device=device)
    assert arm_voxels(g_lost) < 0.2 * arm_voxels(g_clean)
    g_back = restore_missing_parts(g_lost, Views(cams, lost), **kw)
    assert arm_voxels(g_back) >= 0.8 * arm_voxels(g_clean), (arm_voxels(g_back), arm_voxels(g_clean))
    assert g_back.volume < 1.1 * g_clean.volume  # the arm, not the tolerant carve's whole shell
    # the same loss judged too small to be a part: nothing restored
    assert restore_missing_parts(g_lost, Views(cams, lost), min_share=0.5, **kw) is g_lost
    # carve_hull restores when asked, on 6+ cameras only
    hull = dict(resolution=48, tolerance=0, device=device)
    assert carve_hull(Views(cams, lost), min_views=7, restore_missing=True, **hull)[0].volume \
        == pytest.approx(g_back.volume)
    assert carve_hull(Views(cams, lost), min_views=7, **hull)[0].volume == pytest.approx(g_lost.volume)
    five = Views(cams[:5], lost[:5])
    assert carve_hull(five, min_views=4, restore_missing=True, **hull)[0].volume == pytest.approx(
        carve(lost[:5], cams[:5], resolution=48, min_views=4, device=device).volume)
