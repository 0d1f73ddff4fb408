"""The smooth silhouette objective: kernels vs NumPy references, and adjoints vs float64 central differences."""

import numpy as np
import pytest
from warpfit.capture.cameras import look_at
from warpfit.errors import ShapeError
from warpfit.fitting.objective import (
    Objective,
    contour_points,
    mesh_edges,
    signed_distance,
)
from warpfit.metrics import iou as mask_iou

import ref_objective as ref
from objective_scenes import _grad_error, _ring, _scene, _wp  # noqa: F401

# --- host helpers -----------------------------------------------------------------------------------------


def test_mesh_edges_closed_and_open():
    _, F = ref.ellipsoid_mesh(n_lat=5, n_lon=7)
    edges, ef = mesh_edges(F)
    assert len(edges) == 3 * len(F) // 2 and (ef >= 0).all()
    for (i, j), (f0, f1) in zip(edges, ef):
        assert i < j
        for f in (f0, f1):
            assert {i, j} <= set(F[f].tolist())
    # two triangles sharing one edge: 5 edges, 4 on the border
    edges, ef = mesh_edges(np.array([[0, 1, 2], [2, 1, 3]]))
    assert len(edges) == 5 and (ef[:, 1] < 0).sum() == 4
    shared = np.flatnonzero(ef[:, 1] >= 0)
    assert edges[shared].tolist() == [[1, 2]]
    with pytest.raises(ShapeError):
        mesh_edges(np.zeros((3, 4), int))


@pytest.mark.parametrize("case", ["random", "one_pixel", "full", "border", "odd"])
def test_signed_distance_against_brute_force(case, rng, device):
    shapes = {"random": (9, 11), "one_pixel": (5, 6), "full": (4, 5), "border": (6, 6), "odd": (7, 3)}
    h, w = shapes[case]
    m = np.zeros((h, w), np.uint8)
    if case == "random":
        m = (rng.random((h, w)) < 0.4).astype(np.uint8)
    elif case == "one_pixel":
        m[2, 3] = 1
    elif case == "full":
        m[:] = 1
    elif case == "border":
        m[:, :2] = 1
    else:
        m[2:5, 1] = 1
    d = signed_distance(m, device=device)
    yy, xx = np.mgrid[0:h, 0:w]
    pix = np.stack([yy.ravel(), xx.ravel()], 1)
    inside = pix[m.ravel() != 0]
    outside = pix[m.ravel() == 0]
    for (y, x), v in zip(pix, d.ravel()):
        if m[y, x]:
            if len(outside):
                want = -(np.sqrt(((outside - [y, x]) ** 2).sum(1)).min() - 0.5)
            else:  # full mask: distance to just beyond the image border
                want = -(min(y + 1, h - y, x + 1, w - x) - 0.5)
        else:
            want = np.sqrt(((inside - [y, x]) ** 2).sum(1)).min() - 0.5
        assert v == pytest.approx(want, abs=1e-5)


def test_signed_boundary_distance_rejects_bad_input(device):
    import warp as wp
    from warpfit.ops.distance import signed_boundary_distance

    with pytest.raises(ShapeError, match="'masks' expects a 3-D warp.array of uint8"):
        signed_boundary_distance(wp.zeros((2, 4, 4), dtype=wp.float32, device=device), [0, 0])
    with pytest.raises(ShapeError, match="'set_pixels' expects \\(2,\\)"):
        signed_boundary_distance(wp.zeros((2, 4, 4), dtype=wp.uint8, device=device), [0])


def test_signed_distance_empty_mask_is_large():
    d = signed_distance(np.zeros((4, 5)))
    assert (d >= 9).all()


@pytest.mark.parametrize("where", ["whole", "blob", "corner"])
def test_contour_points_against_brute_force(rng, where):
    H, W = 11, 13
    m = (rng.random((H, W)) < 0.5).astype(np.uint8)
    if where == "blob":  # away from the borders (the points are taken in the silhouette's box)
        m[:3], m[-2:], m[:, :4], m[:, -3:] = 0, 0, 0, 0
    elif where == "corner":
        m[3:], m[:, 4:] = 0, 0
    got = contour_points(m).tolist()
    pts = {tuple(p) for p in got}
    want = set()
    for y in range(H):
        for x in range(W):
            if x + 1 < W and m[y, x] != m[y, x + 1]:
                want.add((x + 0.5, float(y)))
            if y + 1 < H and m[y, x] != m[y + 1, x]:
                want.add((float(x), y + 0.5))
    assert pts == want and len(got) == len(want)
    assert len(contour_points(np.ones((3, 3)))) == 0  # image borders are not contour
    assert contour_points(np.zeros((3, 3))).shape == (0, 2)


def test_mask_iou():
    a = np.zeros((3, 4, 4), np.uint8)
    b = a.copy()
    a[0, :2] = 1
    b[0, 1:3] = 1
    a[1] = 1
    b[1] = 1
    np.testing.assert_allclose(mask_iou(a, b), [4 / 12, 1.0, 1.0])


# --- kernels vs references --------------------------------------------------------------------------------

def test_project_and_classify_against_reference(device, rng):
    wp = _wp()
    from warpfit.capture.cameras import camera_args
    from warpfit.ops import classify_faces, project_vertices

    V, F = ref.ellipsoid_mesh(n_lat=6, n_lon=9)
    cams = _ring(2, dist=[0.05, -0.01, 0.001, -0.002, 0.0])
    # one camera sits inside the mesh's reach: put a vertex behind it
    V = V.copy()
    V[3] = cams[1].center + 0.5 * (cams[1].center - [0, 0, 1.0]) / np.linalg.norm(cams[1].center - [0, 0, 1.0])
    v = wp.array(V.astype(np.float32), dtype=wp.vec3, device=device)
    ca = camera_args(cams, device)
    uv, depth = project_vertices(v, ca)
    faces = wp.array(F, dtype=wp.int32, device=device)
    facing = classify_faces(faces, uv, depth, ca).numpy().reshape(2, -1)
    uv = uv.numpy().reshape(2, -1, 2)
    depth = depth.numpy().reshape(2, -1)
    for k, c in enumerate(cams):
        ruv, z = ref.project(c, V)
        ok = z > c.near
        np.testing.assert_allclose(uv[k][ok], ruv[ok], atol=2e-3)
        np.testing.assert_allclose(depth[k], z, atol=1e-5)
        want = ref.facing(uv[k].astype(float), depth[k].astype(float), F, c.near)
        np.testing.assert_array_equal(facing[k], want)
    assert (facing[1] == 0).any() and (facing[0] != 0).all()


@pytest.mark.parametrize("custom", [True, False])
@pytest.mark.parametrize("with_depth", [False, True])
def test_projection_adjoint_matches_float64_central_differences(device, rng, custom, with_depth):
    """project_vertices' backward (the hand-written adjoint; cameras that require gradients: Warp's generated one)
    against float64 central differences of the NumPy projection: radial + tangential distortion, skew, a vertex
    behind one camera; with ``with_depth`` the camera depths carry a gradient too."""
    import dataclasses

    import warpfit.ops.contour as osil
    from warpfit.capture.cameras import camera_args

    wp = _wp()
    V, _ = ref.ellipsoid_mesh(n_lat=5, n_lon=7)
    cams = _ring(3, dist=[0.25, -0.05, 0.004, -0.006, 0.01])
    K = cams[0].K.copy()
    K[0, 1] = 2.5  # skew
    cams[0] = dataclasses.replace(cams[0], K=K)
    V = V.copy()
    V[3] = cams[1].center + 0.5 * (cams[1].center - [0, 0, 1.0]) / np.linalg.norm(cams[1].center - [0, 0, 1.0])
    w = rng.standard_normal((len(cams), len(V), 2))
    wz = rng.standard_normal((len(cams), len(V))) if with_depth else np.zeros((len(cams), len(V)))
    v = wp.array(V.astype(np.float32), dtype=wp.vec3, device=device, requires_grad=True)
    ca = camera_args(cams, device)
    if not custom:
        ca.requires_grad = True
    depth = wp.zeros(len(cams) * len(V), dtype=float, device=device, requires_grad=with_depth)
    tape = wp.Tape()
    with tape:
        uv, depth = osil.project_vertices(v, ca, depth=depth)
    assert [callable(e) for e in tape.launches] == [custom]  # the hand-written backward, or the kernel's
    grads = {uv: wp.array(w.reshape(-1, 2).astype(np.float32), dtype=wp.vec2, device=device)}
    if with_depth:
        grads[depth] = wp.array(wz.ravel().astype(np.float32), dtype=float, device=device)
    tape.backward(grads=grads)
    g = v.grad.numpy().astype(float)

    def f(x):
        total = 0.0
        for k, c in enumerate(cams):
            ruv, z = ref.project(c, x)
            total += float((w[k] * ruv)[z > c.near].sum()) + float(wz[k] @ z)
        return total

    fd = ref.central_difference(f, V)
    assert np.abs(fd[3]).sum() > 0 and np.abs(g[3]).sum() > 0  # seen by the other two cameras only
    assert _grad_error(g, fd) < 1e-4, _grad_error(g, fd)
    # negative controls: a gradient off by a factor 2, and one that drops the distortion's Jacobian
    assert _grad_error(2 * g, fd) > 0.5
    plain = [dataclasses.replace(c, dist=np.zeros(5)) for c in cams]

    def f_plain(x):
        return sum(float((w[k] * ref.project(c, x)[0])[ref.project(c, x)[1] > c.near].sum())
                   + float(wz[k] @ ref.project(c, x)[1]) for k, c in enumerate(plain))

    assert _grad_error(ref.central_difference(f_plain, V), fd) > 1e-2  # 100x the tolerance above


def test_outline_selection_and_matching_against_reference(device):
    V, F, cams, obs, obj = _scene(device, n_cams=3)
    wp = _wp()
    v = wp.array(V.astype(np.float32), dtype=wp.vec3, device=device)
    obj.select(v)
    sel = obj.selection()
    uv = obj._sel_uv.numpy().reshape(len(cams), -1, 2).astype(float)
    depth = obj._sel_depth.numpy().reshape(len(cams), -1).astype(float)
    model = obj.raster.masks.numpy()
    for k, c in enumerate(cams):
        fs = ref.facing(uv[k], depth[k], F, c.near)
        want, side = ref.outline(obj.edges_np, obj.edge_faces_np, fs, uv[k], model[k], return_side=True)
        np.testing.assert_array_equal(sel["outline"][k], want)
        np.testing.assert_array_equal(sel["side"][k], side)
        assert len(want) > 10
        # compacted in increasing edge id (a scan, not atomics): the same order on every run
        raw = obj.outline.numpy()[k, : obj.counts.numpy()[k]]
        np.testing.assert_array_equal(raw, want)
        # nearest edge: ties may pick either edge, so compare distances
        got = sel["match"][k]
        best = ref.match(sel["points"][k].astype(float), want, obj.edges_np, uv[k])
        for p, e1, e2 in zip(sel["points"][k].astype(float), got, best):
            d1 = ref.seg_dist2(p, uv[k][obj.edges_np[e1, 0]], uv[k][obj.edges_np[e1, 1]])
            d2 = ref.seg_dist2(p, uv[k][obj.edges_np[e2, 0]], uv[k][obj.edges_np[e2, 1]])
            assert d1 == pytest.approx(d2, rel=1e-4, abs=1e-4)


def test_outline_excludes_edges_hidden_inside_the_silhouette(device):
    """Two ellipsoids one behind the other: the far one's outline inside the near one's silhouette is dropped."""
    from warpfit.ops import rasterize_masks

    wp = _wp()
    V1, F1 = ref.ellipsoid_mesh(center=(0, -0.5, 1.0), radii=(0.3, 0.3, 0.3), n_lat=8, n_lon=12)
    V2, F2 = ref.ellipsoid_mesh(center=(0, 0.5, 1.0), radii=(0.15, 0.15, 0.15), n_lat=8, n_lon=12)
    V = np.concatenate([V1, V2])
    F = np.concatenate([F1, F2 + len(V1)]).astype(np.int32)
    cam = look_at("c0", [0, -3.0, 1.0], [0, 0, 1.0], width=64, height=64, focal=60)
    obs = rasterize_masks(V, F, [cam])
    obj = Objective([cam], obs, F, len(V), device=device)
    obj.select(wp.array(V.astype(np.float32), dtype=wp.vec3, device=device))
    out = obj.selection()["outline"][0]
    owners = obj.edges_np[out, 0] >= len(V1)
    assert len(out) > 10 and not owners.any()


@pytest.mark.parametrize("robust,one_sided", [("l2", True), ("l2", False), ("huber", True), ("gm", False)])
def test_terms_against_reference(device, robust, one_sided):
    V, F, cams, obs, obj = _scene(device, n_cams=3, robust=robust, robust_scale=1.5, samples=3, one_sided=one_sided)
    e = obj.value(V)
    sel = obj.selection()
    total, m2i, i2m = ref.objective(V, cams, obj.dist.numpy().astype(float), obj.weights_np.astype(float), sel,
                                    obj.edges_np, samples=3, robust=robust, scale=1.5, one_sided=one_sided)
    terms = obj.terms()
    np.testing.assert_allclose(terms["model_to_image"], m2i, rtol=2e-3, atol=1e-7)
    np.testing.assert_allclose(terms["image_to_model"], i2m, rtol=2e-3, atol=1e-7)
    assert e == pytest.approx(total, rel=2e-3)
    assert (m2i > 0).all() and (i2m > 0).all()


def test_bilinear_and_point_segment_references_agree_with_kernels(device, rng):
    """A single outline edge and contour point, against hand-made distance maps (bilinear, off-image skip)."""
    V, F, cams, obs, obj = _scene(device, n_cams=1)
    wp = _wp()
    d = rng.normal(size=obj.dist.shape).astype(np.float32)
    obj.dist = wp.array(d, dtype=wp.float32, device=device)
    e = obj.value(V)
    total, _, _ = ref.objective(V, cams, d.astype(float), obj.weights_np.astype(float), obj.selection(),
                                obj.edges_np)
    assert e == pytest.approx(total, rel=1e-3)


def test_value_is_small_at_the_truth_and_grows_with_misfit(device):
    from warpfit.ops import rasterize_masks

    V, F = ref.ellipsoid_mesh(n_lat=9, n_lon=14)
    cams = _ring(3)
    obj = Objective(cams, rasterize_masks(V, F, cams), F, len(V), device=device)
    e0 = obj.value(V)
    e1 = obj.value(V + [0.03, 0, 0])
    e2 = obj.value(V + [0.06, 0, 0])
    assert e0 < 0.3 * e1 < 0.3 * e2
    assert obj.exact(V)["iou"].min() == 1.0 and obj.exact(V)["eq5"] == 0.0


def test_gate_points_drops_what_no_body_explains(device):
    """A 'floor shadow' block attached to the silhouette: gate_points keeps exactly the contour points within
    fraction x the model's size of the model mask (NumPy EDT reference), lowers the image-to-model term at the
    truth, and gate_points(None) restores every point and the value to the bit."""
    from scipy import ndimage
    from warpfit.ops import rasterize_masks

    V, F = ref.ellipsoid_mesh(n_lat=9, n_lon=14)
    cams = _ring(2)
    model = rasterize_masks(V, F, cams)
    obs = model.copy()
    for k in range(2):
        ys, xs = np.nonzero(model[k])
        obs[k, ys.max() - 2: ys.max() + 12, xs.min() - 14: xs.min() + 6] = 1  # touches the person, reaches out
    obj = Objective(cams, obs, F, len(V), device=device)
    e_all = obj.value(V)
    i2m_all = obj.terms()["image_to_model"].copy()
    all_pts = [p.copy() for p in obj.selection()["points"]]
    kept = obj.gate_points(V, 0.1)
    assert obj.gated and np.all((kept > 0.3) & (kept < 1.0)), kept
    sel = obj.selection()["points"]
    for k in range(2):
        ys, xs = np.nonzero(model[k])
        limit = 0.1 * max(ys.max() - ys.min(), xs.max() - xs.min()) + 1.0
        d = ndimage.distance_transform_edt(model[k] == 0)
        p = all_pts[k]
        near = np.minimum(d[np.floor(p[:, 1]).astype(int), np.floor(p[:, 0]).astype(int)],
                          d[np.ceil(p[:, 1]).astype(int), np.ceil(p[:, 0]).astype(int)]) <= limit
        np.testing.assert_array_equal(sel[k], p[near])
        assert near.sum() < len(p)
    obj.value(V)
    assert np.all(obj.terms()["image_to_model"] < 0.2 * i2m_all), (obj.terms(), i2m_all)
    np.testing.assert_array_equal(obj.gate_points(None), [1.0, 1.0])
    assert not obj.gated and obj.value(V) == e_all
    for k in range(2):
        np.testing.assert_array_equal(obj.selection()["points"][k], all_pts[k])


def test_objective_rejects_bad_input(device):
    V, F = ref.ellipsoid_mesh(n_lat=4, n_lon=6)
    cams = _ring(2)
    with pytest.raises(ShapeError):
        Objective(cams, np.zeros((3, 72, 64), np.uint8), F, len(V), device=device)
    with pytest.raises(ShapeError):
        Objective(cams, np.zeros((2, 70, 64), np.uint8), F, len(V), device=device)
    with pytest.raises(ShapeError):
        Objective(cams, np.zeros((2, 72, 64), np.uint8), F, len(V), device=device, robust="l1")


def test_outline_capacity_grows(device):
    V, F, cams, obs, obj = _scene(device, n_cams=2, outline_capacity=4)
    e_small = obj.value(V)
    assert obj.outline.shape[1] > 4
    _, _, _, _, big = _scene(device, n_cams=2)
    assert e_small == pytest.approx(big.value(V), rel=1e-5)


# --- the terms' fixed-order sums -----------------------------------------------------------------------

def test_camera_sums_kernel_against_numpy(device, rng):
    """Per-camera sums of the first counts[k] values (none, one, all, more than the row holds), accumulated."""
    wp = _wp()
    from warpfit.kernels import contour as ks

    vals = rng.normal(size=(4, 37)) * 10.0 ** rng.integers(-8, 3, size=(4, 37))
    counts = np.array([0, 1, 37, 50], np.int32)
    pc0, t0 = rng.normal(size=4), rng.normal(size=1)
    pc = wp.array(pc0, dtype=wp.float64, device=device)
    tot = wp.array(t0, dtype=wp.float64, device=device)
    parts = wp.zeros(4, dtype=wp.float64, device=device)
    wp.launch_tiled(ks.camera_sums_kernel, dim=[4], inputs=[wp.array(vals, dtype=wp.float64, device=device),
                    wp.array(counts, dtype=wp.int32, device=device)], outputs=[parts], block_dim=64, device=device)
    wp.launch(ks.add_camera_parts_kernel, dim=1, inputs=[parts], outputs=[pc, tot], device=device)
    want = np.array([vals[k, : min(c, 37)].sum() for k, c in enumerate(counts)])
    np.testing.assert_allclose(pc.numpy(), pc0 + want, rtol=1e-12, atol=1e-12)
    assert tot.numpy()[0] == pytest.approx(t0[0] + want.sum(), rel=1e-12)


def test_fixed_point_scatter_gather_against_float64(device, rng):
    """The backward's scatter (edge gradients x the camera's output adjoint, 64-bit fixed point) and gather
    into (K * V,) vertex gradients, against float64 sums: magnitudes over 9 decades, entries without an edge,
    a camera with no entry, a camera whose adjoint is zero; the sums are cleared for the next backward."""
    wp = _wp()
    from warpfit.kernels import contour as ks

    K, V, n = 4, 11, 29
    edges = np.array([(a, b) for a in range(V) for b in range(a + 1, V)], np.int32)[rng.permutation(55)[:15]]
    g = rng.normal(size=(K * n, 4)) * 10.0 ** rng.integers(-6, 4, size=(K * n, 1))
    ge = rng.integers(0, len(edges), size=K * n).astype(np.int32)
    ge[rng.random(K * n) < 0.2] = -1
    ge[2 * n: 3 * n] = -1  # camera 2: nothing
    adj_pc = rng.normal(size=K)
    adj_pc[3] = -0.7  # camera 3: total + per-camera adjoint = 0
    adj_t = np.array([0.7])
    gmax = np.zeros(K, np.float32)
    for k in range(K):
        sel = ge[k * n: (k + 1) * n] >= 0
        gmax[k] = np.abs(g[k * n: (k + 1) * n][sel].astype(np.float32)).max(initial=0.0)
    uv0 = rng.normal(size=(K * V, 2))
    want = uv0.copy()
    for i in np.flatnonzero(ge >= 0):
        k = i // n
        a, b = edges[ge[i]]
        c = adj_t[0] + adj_pc[k]
        want[k * V + a] += c * g[i, :2].astype(np.float32)
        want[k * V + b] += c * g[i, 2:].astype(np.float32)
    args = [wp.array(g.astype(np.float32), dtype=wp.vec4, device=device), wp.array(ge, dtype=wp.int32, device=device),
            wp.array(gmax, dtype=wp.float32, device=device), wp.array(adj_pc, dtype=wp.float64, device=device),
            wp.array(adj_t, dtype=wp.float64, device=device)]
    acc = wp.zeros(2 * K * V, dtype=wp.int64, device=device)
    uv = wp.array(uv0.astype(np.float32), dtype=wp.vec2, device=device)
    wp.launch(ks.scatter_edge_gradients_kernel, dim=K * n,
              inputs=args + [wp.array(edges, dtype=wp.int32, device=device), V], outputs=[acc], device=device)
    wp.launch(ks.gather_vertex_gradients_kernel, dim=K * V, inputs=[acc] + args[2:] + [n], outputs=[uv],
              device=device)
    got = uv.numpy().astype(np.float64)
    scale = np.abs(want - uv0).max()
    assert scale > 1.0
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6 * np.abs(want).max())
    np.testing.assert_array_equal(got[3 * V:], uv0[3 * V:].astype(np.float32))  # adjoint 0: untouched
    assert not acc.numpy().any()
    # a non-finite gradient in camera 1: all its vertices get NaN (a fixed-point sum cannot carry it), the other
    # cameras are unaffected
    g_bad = g.astype(np.float32)
    first = n + int(np.flatnonzero(ge[n: 2 * n] >= 0)[0])
    g_bad[first, 1] = np.nan
    gmax_bad = gmax.copy()
    gmax_bad[1] = np.inf  # what the term kernels record for it (largest_component)
    uv_bad = wp.array(uv0.astype(np.float32), dtype=wp.vec2, device=device)
    args_bad = [wp.array(g_bad, dtype=wp.vec4, device=device), args[1],
                wp.array(gmax_bad, dtype=wp.float32, device=device)] + args[3:]
    wp.launch(ks.scatter_edge_gradients_kernel, dim=K * n,
              inputs=args_bad + [wp.array(edges, dtype=wp.int32, device=device), V], outputs=[acc], device=device)
    wp.launch(ks.gather_vertex_gradients_kernel, dim=K * V, inputs=[acc] + args_bad[2:] + [n], outputs=[uv_bad],
              device=device)
    bad = uv_bad.numpy()
    assert np.isnan(bad[V: 2 * V]).all()
    np.testing.assert_array_equal(bad[:V], got[:V].astype(np.float32))
    np.testing.assert_array_equal(bad[2 * V:], got[2 * V:].astype(np.float32))
    assert not acc.numpy().any()
    # negative control: a's and b's gradients swapped is far off
    swap = uv0.copy()
    for i in np.flatnonzero(ge >= 0):
        k, (a, b) = i // n, edges[ge[i]]
        swap[k * V + a] += (adj_t[0] + adj_pc[k]) * g[i, 2:]
        swap[k * V + b] += (adj_t[0] + adj_pc[k]) * g[i, :2]
    assert np.abs(got - swap).max() > 1e-2 * scale


def test_largest_component_flags_non_finite(device):
    """The term kernels' per-camera maximum: max |component|, +inf for a NaN or inf component (np.maximum would
    drop a NaN the way fmax does, and the fixed-point scatter could not carry it)."""
    wp = _wp()
    from warpfit.kernels import contour as ks

    @wp.kernel
    def largest(a: wp.array(dtype=wp.vec2), b: wp.array(dtype=wp.vec2), out: wp.array(dtype=float)):
        i = wp.tid()
        out[i] = ks.largest_component(a[i], b[i])

    a = np.array([[1.0, -3.0], [0.0, 0.0], [np.nan, 1.0], [2.0, 1.0], [0.5, -0.25]], np.float32)
    b = np.array([[2.0, 0.5], [-0.0, 0.0], [1.0, 1.0], [1.0, -np.inf], [-7.0, 1.0]], np.float32)
    out = wp.zeros(len(a), dtype=float, device=device)
    wp.launch(largest, dim=len(a), inputs=[wp.array(a, dtype=wp.vec2, device=device),
                                           wp.array(b, dtype=wp.vec2, device=device)], outputs=[out], device=device)
    np.testing.assert_array_equal(out.numpy(), [3.0, 0.0, np.inf, np.inf, 7.0])
