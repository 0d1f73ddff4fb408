"""Raster family: projection and mesh silhouettes against NumPy (brute force) and OpenCV references."""

import numpy as np
import pytest

import ref_raster as ref
from warpfit.capture.cameras import Camera, look_at
from warpfit.errors import ShapeError
from warpfit.ops import project_points, rasterize_masks
from warpfit.ops.raster import RasterPlan


def pixel_camera(width, height, name="pix"):
    """A camera whose pixel coordinates are the world x, y at z = 1, with exact float32 arithmetic."""
    return Camera(name, width, height, np.eye(3), np.eye(3), np.zeros(3))


def lift(uv):
    """(N, 2) pixel coordinates -> (N, 3) world points seen at exactly those pixels by pixel_camera."""
    uv = np.asarray(uv, np.float64)
    return np.concatenate([uv, np.ones((len(uv), 1))], axis=1)


def snap(x, q=16):
    return np.round(np.asarray(x) * q) / q


def jittered_grid(rng, nx, ny, width, height, jitter=0.35):
    """A planar triangulation of [0, width-1] x [0, height-1]: (N, 2) vertices on a 1/16 grid, (F, 3) faces
    with random diagonals and windings. Many pixel centres fall exactly on its edges and vertices."""
    xs = np.linspace(0, width - 1, nx)
    ys = np.linspace(0, height - 1, ny)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx, gy], -1).reshape(-1, 2)
    inner = (gx > 0) & (gx < width - 1) & (gy > 0) & (gy < height - 1)
    step = np.array([xs[1] - xs[0], ys[1] - ys[0]])
    pts[inner.ravel()] += rng.uniform(-jitter, jitter, (inner.sum(), 2)) * step
    pts = snap(pts)
    faces = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            a, b, c, d = j * nx + i, j * nx + i + 1, (j + 1) * nx + i + 1, (j + 1) * nx + i
            tris = [(a, b, c), (a, c, d)] if rng.random() < 0.5 else [(a, b, d), (b, c, d)]
            for t in tris:
                faces.append(t if rng.random() < 0.5 else t[::-1])
    return pts, np.asarray(faces, np.int32)


def random_cameras(rng, n, width, height, distort=True):
    cams = []
    for i in range(n):
        az = rng.uniform(0, 2 * np.pi)
        eye = [3.0 * np.cos(az), 3.0 * np.sin(az), rng.uniform(0.5, 2.0)]
        dist = [rng.uniform(-0.15, 0.05), rng.uniform(-0.02, 0.02), rng.uniform(-2e-3, 2e-3),
                rng.uniform(-2e-3, 2e-3), 0.0] if distort else None
        cams.append(look_at(f"cam{i}", eye, [0.0, 0.0, 1.0] + rng.normal(0, 0.05, 3), width=width, height=height,
                            focal=rng.uniform(0.8, 1.4) * width, dist=dist))
    return cams


# --- exact agreement with the brute-force reference (pixel space, exact arithmetic) ----------------------

def test_random_triangles_exact(device, rng):
    H, W = 23, 31
    uv = snap(rng.uniform(-4, [W + 3, H + 3], (60, 2)))
    faces = rng.integers(0, 60, (40, 3)).astype(np.int32)
    got = rasterize_masks(lift(uv), faces, [pixel_camera(W, H)], device=device)[0]
    want, _ = ref.raster_mesh_2d(uv, faces, H, W)
    np.testing.assert_array_equal(got, want)


def test_shared_edges_partition_exactly_once(device, rng):
    """A triangulated rectangle: every pixel centre inside is covered by exactly one triangle (top-left
    rule), so there are neither cracks nor double cover, and the kernel matches pixel for pixel."""
    H, W = 29, 37
    uv, faces = jittered_grid(rng, 7, 6, W, H)
    _, count = ref.raster_mesh_2d(uv, faces, H, W)
    assert count.max() == 1
    # the closed rectangle's boundary is at x=0, x=W-1, y=0, y=H-1; the top-left rule keeps left/top
    # boundary pixels and drops right/bottom ones: the interior is covered exactly once
    assert (count[1:-1, 1:-1] == 1).all()
    got = rasterize_masks(lift(uv), faces, [pixel_camera(W, H)], device=device)[0]
    np.testing.assert_array_equal(got, (count > 0).astype(np.uint8))
    # the negative control: a rule that also takes bottom/right edges would cover shared edges twice
    on_edge = 0
    for f in faces:
        a, b, c = uv[f]
        if ref.edge_function(a, b, c) == 0:
            continue
        ys, xs = np.mgrid[0:H, 0:W]
        p = np.stack([xs, ys], -1).astype(float)
        on_edge += sum(int((ref.edge_function(u, v, p) == 0).sum()) for u, v in ((a, b), (b, c), (c, a)))
    assert on_edge > 0, "the test grid must put pixel centres exactly on edges"


def test_closed_mesh_no_cracks(device):
    """An icosphere's silhouette is a filled disc: front and back layers each cover every pixel inside it."""
    v, f = ref.icosphere(2, 0.6, (0, 0, 1))
    cam = look_at("c", [0.0, -3.0, 1.0], [0, 0, 1], width=64, height=64, focal=80.0)
    uv, z = cam.project(v)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    front = np.einsum("ij,ij->i", n, v[f[:, 0]] - cam.center) < 0
    m_front = rasterize_masks(v, f[front], [cam], device=device)[0]
    m_back = rasterize_masks(v, f[~front], [cam], device=device)[0]
    m_all = rasterize_masks(v, f, [cam], device=device)[0]
    np.testing.assert_array_equal(m_front, m_all)  # no crack in the front layer
    np.testing.assert_array_equal(m_back, m_all)
    _, count = ref.raster_mesh_2d(uv, f[front], 64, 64)
    assert count.max() == 1


def test_one_pixel_triangles(device):
    H, W = 9, 11
    tris = [[(3.9, 4.9), (4.2, 4.9), (4.0, 5.2)],  # contains centre (4, 5) only
            [(6.2, 2.2), (6.8, 2.2), (6.5, 2.7)],  # between centres: nothing
            [(0.0, 0.0), (0.5, 0.0), (0.0, 0.5)],  # corner pixel, centre on two edges (top, left): covered
            [(10.0, 8.0), (9.5, 8.0), (10.0, 7.5)]]  # bottom-right corner, centre on right/bottom edges: not
    uv = np.asarray(tris, float).reshape(-1, 2)
    faces = np.arange(len(uv), dtype=np.int32).reshape(-1, 3)
    got = rasterize_masks(lift(uv), faces, [pixel_camera(W, H)], device=device)[0]
    want = np.zeros((H, W), np.uint8)
    want[5, 4] = 1
    want[0, 0] = 1
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got, ref.raster_mesh_2d(uv, faces, H, W)[0])


@pytest.mark.parametrize("size", [(1, 1), (1, 17), (13, 1), (7, 13), (33, 2)])
def test_odd_sizes_and_borders(device, rng, size):
    H, W = size
    uv = snap(rng.uniform(-3, [W + 2, H + 2], (30, 2)))
    faces = rng.integers(0, 30, (20, 3)).astype(np.int32)
    big = np.array([[-50, -50], [3 * W + 60, -50], [-50, 3 * H + 60]], float)  # covers the whole image
    uv = np.concatenate([uv, big])
    got = rasterize_masks(lift(uv), faces, [pixel_camera(W, H)], device=device)[0]
    np.testing.assert_array_equal(got, ref.raster_mesh_2d(uv, faces, H, W)[0])
    full = rasterize_masks(lift(uv), np.array([[30, 31, 32]], np.int32), [pixel_camera(W, H)], device=device)[0]
    assert full.all()


def test_empty_mesh(device):
    cams = [pixel_camera(8, 5)]
    m = rasterize_masks(np.zeros((0, 3)), np.zeros((0, 3), np.int32), cams, device=device)
    assert m.shape == (1, 5, 8) and m.dtype == np.uint8 and not m.any()
    m, ids = rasterize_masks(lift(np.zeros((3, 2))), np.zeros((0, 3), np.int32), cams, return_triangle_ids=True,
                             device=device)
    assert not m.any() and (ids == -1).all()


# --- general cameras with distortion ------------------------------------------------------------------

def test_projection_matches_opencv(device, rng):
    import cv2

    cams = random_cameras(rng, 4, 640, 480)
    pts = rng.uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 2.0], (200, 3))
    got = project_points(pts, cams, device=device)
    assert got.shape == (4, 200, 3) and got.dtype == np.float32
    for k, c in enumerate(cams):
        rvec = cv2.Rodrigues(np.ascontiguousarray(c.R))[0]
        uv, _ = cv2.projectPoints(pts, rvec, c.t, c.K, c.dist)
        np.testing.assert_allclose(got[k, :, :2], uv[:, 0], atol=2e-3)
        np.testing.assert_allclose(got[k, :, 2], c.to_camera(pts)[:, 2], rtol=1e-5)
        assert np.abs(got[k, :, :2] - uv[:, 0]).max() > 0  # float32 vs float64: not a copy of the reference
    # behind the camera: NaN pixels
    behind = cams[0].center - 2.0 * cams[0].forward
    out = project_points(behind[None], cams[:1], device=device)
    assert np.isnan(out[0, 0, :2]).all() and out[0, 0, 2] < 0


def test_mesh_matches_reference_with_distortion(device, rng):
    v, f = ref.icosphere(2, 0.45, (0, 0, 1))
    v = v * [1.0, 0.7, 1.6] + [0.0, 0.0, -0.6]  # an ellipsoid, roughly body-sized
    cams = random_cameras(rng, 3, 71, 53)
    got = rasterize_masks(v, f, cams, device=device)
    for k, c in enumerate(cams):
        want = ref.raster_mesh(v, f, c)
        assert want.sum() > 100
        # float32 kernel vs float64 reference: only pixel centres within rounding of an edge may differ
        assert (got[k] != want).sum() <= 2


def test_full_size_against_fillconvexpoly(device, rng):
    """cv2.fillConvexPoly per triangle (sub-pixel shift) on full-size masks: >= 99.9% of pixels agree, and
    OpenCV's fill (which includes every pixel an edge touches) is a superset of ours."""
    v, f = ref.icosphere(3, 0.35, (0, 0, 1))
    cams = random_cameras(rng, 2, 1004, 1004)
    got = rasterize_masks(v, f, cams, device=device)
    for k, c in enumerate(cams):
        want = ref.fill_convex_poly_masks(v, f, c)
        assert want.sum() > 10000
        assert (got[k] == want).mean() >= 0.999
        assert (got[k] & (1 - want)).sum() <= 5


def test_near_plane(device):
    """Triangles behind the camera or crossing its near plane are skipped, never wrapped around."""
    cam = look_at("c", [0.0, -2.0, 1.0], [0, 0, 1], width=40, height=30, focal=30.0)
    fwd, c0 = cam.forward, cam.center
    right = cam.R[0]
    behind = [c0 - 1.0 * fwd - right, c0 - 1.0 * fwd + right, c0 - 1.2 * fwd + cam.R[1]]
    crossing = [c0 + 1.0 * fwd - 0.2 * right, c0 + 1.0 * fwd + 0.2 * right, c0 - 0.5 * fwd]
    inside = [c0 + 1.0 * fwd - 0.3 * right, c0 + 1.0 * fwd + 0.3 * right, c0 + 1.0 * fwd + 0.3 * cam.R[1]]
    v = np.array(behind + crossing + inside)
    m = rasterize_masks(v, np.array([[0, 1, 2]], np.int32), [cam], device=device)[0]
    assert not m.any()
    m = rasterize_masks(v, np.array([[3, 4, 5]], np.int32), [cam], device=device)[0]
    assert not m.any()
    m = rasterize_masks(v, np.array([[6, 7, 8]], np.int32), [cam], device=device)[0]
    assert m.sum() > 20
    np.testing.assert_array_equal(m, ref.raster_mesh(v, np.array([[6, 7, 8]]), cam))


def test_triangle_ids_nearest(device):
    """Two overlapping squares at different depths: the nearer one's ids win wherever both cover."""
    cam = pixel_camera(20, 16)
    sq = np.array([[2, 2], [14, 2], [14, 12], [2, 12]], float)
    far = np.concatenate([sq, np.full((4, 1), 1.0)], 1) * 2.0  # z = 2, pixels unchanged
    near = np.concatenate([sq + 4, np.ones((4, 1))], 1)  # z = 1
    v = np.concatenate([far, near])
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]], np.int32)
    m, ids = rasterize_masks(v, faces, [cam], return_triangle_ids=True, device=device)
    m, ids = m[0], ids[0]
    want_near = ref.raster_mesh_2d(near[:, :2], faces[2:] - 4, 16, 20)[0].astype(bool)
    assert np.isin(ids[want_near], [2, 3]).all()
    assert np.isin(ids[m.astype(bool) & ~want_near], [0, 1]).all()
    assert (ids[m == 0] == -1).all() and (ids[m == 1] >= 0).all()
    # negative control: the far triangles are drawn there, so a wrong depth test would show them
    m_far = rasterize_masks(v, faces[:2], [cam], device=device)[0].astype(bool)
    assert (m_far & want_near).sum() > 20


def test_triangle_ids_front_faces(device, rng):
    v, f = ref.icosphere(2, 0.5, (0, 0, 1))
    cams = random_cameras(rng, 2, 64, 48, distort=False)
    m, ids = rasterize_masks(v, f, cams, return_triangle_ids=True, device=device)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    for k, c in enumerate(cams):
        front = np.einsum("ij,ij->i", n, v[f[:, 0]] - c.center) < 0
        hit = ids[k][m[k] == 1]
        assert hit.size > 100 and (ids[k][m[k] == 0] == -1).all()
        assert front[hit].mean() > 0.99


def test_multiple_sizes_pad_with_zero(device):
    v, f = ref.icosphere(1, 5.0, (0, 0, 10))
    cams = [Camera("a", 12, 7, np.array([[50.0, 0, 6], [0, 50, 5], [0, 0, 1]]), np.eye(3), np.zeros(3)),
            Camera("b", 9, 10, np.array([[50.0, 0, 6], [0, 50, 5], [0, 0, 1]]), np.eye(3), np.zeros(3))]
    m = rasterize_masks(v, f, cams, device=device)
    assert m.shape == (2, 10, 12)
    assert m[0, :7].all() and not m[0, 7:].any()
    assert m[1, :, :9].all() and not m[1, :, 9:].any()


def test_scale_uses_scaled_camera(device, rng):
    v, f = ref.icosphere(2, 0.5, (0, 0, 1))
    cams = random_cameras(rng, 2, 64, 48)
    a = rasterize_masks(v, f, cams, scale=2, device=device)
    b = rasterize_masks(v, f, [c.scaled(2) for c in cams], device=device)
    assert a.shape == (2, 24, 32)
    np.testing.assert_array_equal(a, b)


def test_plan_reuse_and_warp_io(device, rng):
    import warp as wp

    v, f = ref.icosphere(2, 0.4, (0, 0, 1))
    cams = random_cameras(rng, 3, 48, 40)
    plan = RasterPlan(cams, f, len(v), return_triangle_ids=True, device=device)
    for shift in ([0, 0, 0], [0.3, 0, 0.2], [0, 0, 0]):
        vs = v + shift
        vw = wp.array(vs.astype(np.float32), dtype=wp.vec3, device=device)
        masks, ids = plan.run(vw)
        want_m, want_ids = rasterize_masks(vs, f, cams, return_triangle_ids=True, device=device)
        np.testing.assert_array_equal(masks.numpy(), want_m)  # nothing stale from the previous run
        np.testing.assert_array_equal(ids.numpy(), want_ids)
    out = rasterize_masks(vw, f, cams, device=device)
    assert isinstance(out, wp.array) and out.shape == (3, 40, 48)
    np.testing.assert_array_equal(out.numpy(), want_m)


def test_large_masks_smoke(device):
    """4096 x 4096, a tiny mesh filling much of the image."""
    v, f = ref.icosphere(0, 0.9, (0, 0, 0))
    cam = look_at("big", [0.0, -3.0, 0.0], [0, 0, 0], width=4096, height=4096, focal=4000.0)
    m = rasterize_masks(v, f, [cam], device=device)[0]
    uv, _ = cam.project(v)
    assert m.shape == (4096, 4096) and m[2048, 2048] == 1 and m[0, 0] == 0
    import cv2

    hull = cv2.convexHull(uv.astype(np.float32))
    area = cv2.contourArea(hull)
    assert abs(m.sum() - area) / area < 1e-3


def test_input_errors():
    cams = [pixel_camera(8, 8)]
    with pytest.raises(ShapeError, match="faces"):
        rasterize_masks(np.zeros((3, 3)), np.array([[0, 1, 3]]), cams, device="cpu")
    with pytest.raises(ShapeError, match="vertices"):
        rasterize_masks(np.zeros((3, 2)), np.array([[0, 1, 2]]), cams, device="cpu")
    with pytest.raises(ShapeError, match="finite"):
        rasterize_masks(np.full((3, 3), np.nan), np.array([[0, 1, 2]]), cams, device="cpu")
    with pytest.raises(ShapeError, match="cameras"):
        rasterize_masks(np.zeros((3, 3)), np.array([[0, 1, 2]]), [], device="cpu")
    with pytest.raises(ShapeError, match="4096"):
        rasterize_masks(np.zeros((3, 3)), np.array([[0, 1, 2]]), [pixel_camera(5000, 8)], device="cpu")


def test_plan_graph_capture(device, rng):
    """On CUDA the plan's run (clear + project + raster + ids) replays from a captured graph."""
    import warp as wp

    if not wp.get_device(device).is_cuda:
        pytest.skip("CUDA graphs need a CUDA device")
    v, f = ref.icosphere(2, 0.4, (0, 0, 1))
    cams = random_cameras(rng, 4, 96, 80)
    plan = RasterPlan(cams, f, len(v), return_triangle_ids=True, device=device)
    vw = wp.array(v.astype(np.float32), dtype=wp.vec3, device=device)
    plan.run(vw)  # compile outside the capture
    with wp.ScopedCapture(device=device) as cap:
        plan.run(vw)
    vw.assign((v + [0.2, 0.0, 0.1]).astype(np.float32))
    wp.capture_launch(cap.graph)
    want_m, want_ids = rasterize_masks(v + [0.2, 0.0, 0.1], f, cams, return_triangle_ids=True, device=device)
    np.testing.assert_array_equal(plan.masks.numpy(), want_m)
    np.testing.assert_array_equal(plan.ids.numpy(), want_ids)
