"""warpfit.metrics: exact point-to-mesh distance, symmetric surface distance, joint errors, IoU."""

import numpy as np
import pytest

from warpfit.errors import ShapeError
from warpfit.metrics import (_closest_on_triangles, iou, joint_errors, point_mesh_distance, sample_surface,
                             surface_distance, vertex_error)


def _grid_min_distance(p, a, b, c, n=120):
    """Reference: brute-force minimum over a dense barycentric grid of the triangle (an upper bound)."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    keep = (u + v) <= 1 + 1e-12
    u, v = u[keep], v[keep]
    pts = a + u[:, None] * (b - a) + v[:, None] * (c - a)
    return np.linalg.norm(pts - p, axis=1).min()


def _cube():
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return v, f


def test_closest_point_matches_dense_grid(rng):
    n = 150
    a, b, c, p = (rng.normal(size=(n, 3)) for _ in range(4))
    # degenerate edge cases: a point on a vertex, on an edge, inside, a sliver triangle
    p[0] = a[0]
    p[1] = 0.5 * (b[1] + c[1])
    p[2] = (a[2] + b[2] + c[2]) / 3
    c[3] = a[3] + 1e-9 * (b[3] - a[3])
    q = _closest_on_triangles(p, a, b, c)
    d = np.linalg.norm(p - q, axis=1)
    for i in range(n):
        ref = _grid_min_distance(p[i], a[i], b[i], c[i])
        assert d[i] <= ref + 1e-9  # exact is never worse than any point of the triangle
        # the grid step bounds how far the grid minimum can be above the exact one
        step = max(np.linalg.norm(b[i] - a[i]), np.linalg.norm(c[i] - a[i]), np.linalg.norm(c[i] - b[i])) / 119
        assert ref - d[i] <= step
    assert d[0] == pytest.approx(0, abs=1e-12) and d[1] == pytest.approx(0, abs=1e-12)
    assert d[2] == pytest.approx(0, abs=1e-12)


def test_point_mesh_distance_cube_analytic(rng):
    v, f = _cube()
    p = rng.uniform(-1.5, 2.5, size=(400, 3))
    d = point_mesh_distance(p, v, f)
    # distance to the unit cube's surface, analytic: outside = norm of excess; inside = distance to nearest face
    excess = np.maximum(np.maximum(-p, p - 1), 0)
    outside = np.linalg.norm(excess, axis=1)
    inside = np.minimum(p, 1 - p).min(axis=1)
    ref = np.where((excess > 0).any(axis=1), outside, inside)
    np.testing.assert_allclose(d, ref, atol=1e-12)


def test_point_mesh_distance_far_points_need_growing_candidates(rng):
    # a long thin strip of many triangles and points far off one end: the first k centroids are not enough
    xs = np.linspace(0, 10, 201)
    v = np.concatenate([np.stack([xs, 0 * xs, 0 * xs], 1), np.stack([xs, 0 * xs + 0.01, 0 * xs], 1)])
    n = len(xs)
    f = np.concatenate([np.stack([np.arange(n - 1), np.arange(n - 1) + 1, np.arange(n - 1) + n], 1),
                        np.stack([np.arange(n - 1) + 1, np.arange(n - 1) + n + 1, np.arange(n - 1) + n], 1)])
    p = np.array([[5.0, 3.0, 4.0], [-2.0, 0.0, 0.0], [12.0, 1.0, 1.0]])
    d = point_mesh_distance(p, v, f)
    np.testing.assert_allclose(d, [np.hypot(3 - 0.01, 4.0), 2.0, np.sqrt(4 + (1 - 0.01) ** 2 + 1)], atol=1e-9)


def test_surface_distance_of_scaled_cube():
    v, f = _cube()
    v2 = (v - 0.5) * 1.02 + 0.5  # faces move out by 1 cm
    sd = surface_distance(v, f, v2, f, samples=4000)
    # every point of one surface lies 1 cm from the other except near edges/corners (distance grows to sqrt(2)/sqrt(3) cm)
    assert 0.0099 < sd["mean"] < 0.0105
    assert sd["max"] <= 0.01 * np.sqrt(3) + 1e-9
    same = surface_distance(v, f, v, f, samples=2000)
    assert same["mean"] < 1e-12 and same["p95"] < 1e-12


def test_sample_surface_is_on_the_surface_and_area_uniform(rng):
    v, f = _cube()
    pts = sample_surface(v, f, 6000, seed=3)
    assert point_mesh_distance(pts, v, f).max() < 1e-12
    # six faces of equal area: each holds about a sixth of the samples
    on_face = np.stack([pts[:, 0] < 1e-9, pts[:, 0] > 1 - 1e-9, pts[:, 1] < 1e-9, pts[:, 1] > 1 - 1e-9,
                        pts[:, 2] < 1e-9, pts[:, 2] > 1 - 1e-9], 1).sum(0)
    assert np.all(np.abs(on_face / 6000 - 1 / 6) < 0.03)


def test_joint_errors_and_vertex_error():
    a = {"head": [0, 0, 1], "neck": [0, 0, 0.9], "extra": [1, 1, 1]}
    b = {"head": [0, 0.003, 1], "neck": [0.004, 0, 0.9]}
    je = joint_errors(a, b)
    assert je["per_joint"] == pytest.approx({"head": 0.003, "neck": 0.004})
    assert je["mean"] == pytest.approx(0.0035) and je["max"] == pytest.approx(0.004)
    with pytest.raises(ShapeError):
        joint_errors({"x": [0, 0, 0]}, b)
    ve = vertex_error(np.zeros((4, 3)), np.array([[0, 0, 1.0], [0, 0, 0], [0, 0, 0], [0, 0, 0]]))
    assert ve["mean"] == pytest.approx(0.25) and ve["max"] == pytest.approx(1.0)
    with pytest.raises(ShapeError):
        vertex_error(np.zeros((4, 3)), np.zeros((5, 3)))


def test_iou_cases(rng):
    a = (rng.random((3, 9, 7)) > 0.5).astype(np.uint8)
    b = (rng.random((3, 9, 7)) > 0.5).astype(np.uint8)
    ref = [np.logical_and(a[k], b[k]).sum() / np.logical_or(a[k], b[k]).sum() for k in range(3)]
    np.testing.assert_allclose(iou(a, b), ref)
    empty = np.zeros((2, 4, 4), np.uint8)
    np.testing.assert_allclose(iou(empty, empty), [1.0, 1.0])  # both empty: they agree
    full = np.ones((2, 4, 4), np.uint8)
    np.testing.assert_allclose(iou(full, empty), [0.0, 0.0])
    one = np.zeros((4, 4), np.uint8)
    one[3, 3] = 1
    np.testing.assert_allclose(iou(one, one), [1.0])
    with pytest.raises(ShapeError):
        iou(a, b[:, :8])


def test_mesh_validation():
    v, f = _cube()
    with pytest.raises(ShapeError):
        point_mesh_distance(np.zeros((1, 3)), v, f + 10)
    with pytest.raises(ShapeError):
        surface_distance(v[:, :2], f, v, f)


def _outline_loops(m, axes):
    """Brute-force reference: a set element with any unset or outside neighbour along ``axes``."""
    out = np.zeros(m.shape, bool)
    for idx in np.ndindex(m.shape):
        if not m[idx]:
            continue
        for ax in axes:
            for step in (-1, 1):
                j = list(idx)
                j[ax] += step
                if not 0 <= j[ax] < m.shape[ax] or not m[tuple(j)]:
                    out[idx] = True
    return out


@pytest.mark.parametrize("shape, axes", [((7, 5), None), ((3, 6, 9), (1, 2)), ((4, 5, 6), None), ((1, 1), None),
                                         ((2, 1, 7), (-2, -1))])
def test_outline_matches_loops(shape, axes):
    from warpfit.metrics import outline

    rng = np.random.default_rng(len(shape) * 10 + shape[-1])
    for m in (rng.random(shape) > 0.4, np.ones(shape, bool), np.zeros(shape, bool)):
        want = _outline_loops(m, range(m.ndim) if axes is None else [a % m.ndim for a in axes])
        np.testing.assert_array_equal(outline(m.astype(np.uint8), axes), want)
    # batch axis left out: a camera's outline does not see the neighbouring camera's mask
    b = np.ones((3, 4, 4), bool)
    assert outline(b, (1, 2))[1, 1:3, 1:3].sum() == 0 and outline(b, (1, 2))[1].sum() == 12
    assert outline(b)[1].sum() == 12 and outline(b)[0].sum() == 16  # all axes: cameras 0 and 2 are faces
