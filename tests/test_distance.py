"""Distance family: exact EDT (2D batch, 3D), feature transform, plan reuse / capture, silhouette cost."""

import math

import numpy as np
import pytest

from warpfit.errors import ShapeError, WarpfitError
from warpfit.ops.distance import DistanceTransform, distance_transform, silhouette_cost

from ref_distance import edt_brute, edt_ref, silhouette_cost_ref

TOL = 1e-3


def _wp():
    import warpfit.runtime as rt

    return rt.warp()


def _close(got, want):
    got = np.asarray(got, dtype=np.float64)
    assert got.shape == want.shape
    assert np.array_equal(np.isinf(got), np.isinf(want)), "inf pattern differs"
    fin = np.isfinite(want)
    err = np.abs(got[fin] - want[fin]).max() if fin.any() else 0.0
    assert err <= TOL, f"max error {err}"


def _ellipses(h, w, rng, n=4):
    yy, xx = np.mgrid[:h, :w]
    m = np.zeros((h, w), bool)
    for _ in range(n):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        ry, rx = rng.uniform(1, h / 3 + 1), rng.uniform(1, w / 3 + 1)
        m |= ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 < 1
    return m


def _check_indices(masks, d, idx, ndim, inside=False):
    """Each index points at a site of its own image, at the reported distance."""
    m = np.asarray(masks) != 0
    sites = ~m if inside else m
    spatial = m.shape[-ndim:]
    grid = np.stack(np.indices(spatial), -1)
    flat_sites = sites.reshape((-1,) + spatial)
    flat_idx = idx.reshape((-1,) + spatial + (ndim,))
    flat_d = d.reshape((-1,) + spatial)
    for s, ix, dd in zip(flat_sites, flat_idx, flat_d):
        if not s.any():
            assert (ix == -1).all()
            continue
        assert (ix >= 0).all() and all((ix[..., a] < spatial[a]).all() for a in range(ndim))
        assert s[tuple(np.moveaxis(ix, -1, 0))].all(), "index does not point at a site"
        dist = np.sqrt(((ix - grid) ** 2).sum(-1))
        assert np.abs(dist - dd).max() <= TOL


SHAPES_2D = [(1, 1), (1, 7), (7, 1), (5, 9), (3, 31, 17), (2, 64, 64), (128, 128), (300, 200)]


@pytest.mark.parametrize("shape", SHAPES_2D)
@pytest.mark.parametrize("density", [0.002, 0.05, 0.5])
def test_random_2d_matches_scipy(device, rng, shape, density):
    m = rng.random(shape) < density
    d = distance_transform(m, device=device)
    assert d.dtype == np.float32 and d.shape == m.shape
    _close(d, edt_ref(m))


@pytest.mark.parametrize("inside", [False, True])
def test_blobs_lines_pixels_borders(device, rng, inside):
    h, w = 67, 45
    cases = [_ellipses(h, w, rng) for _ in range(3)]
    for y, x in [(0, 0), (h - 1, w - 1), (0, w - 1), (h // 2, w // 2)]:  # single pixels, corners
        m = np.zeros((h, w), bool)
        m[y, x] = True
        cases.append(m)
    m = np.zeros((h, w), bool); m[:, 3] = True; cases.append(m)  # thin vertical line
    m = np.zeros((h, w), bool); m[h - 1, :] = True; cases.append(m)  # bottom border row
    m = np.zeros((h, w), bool); np.fill_diagonal(m, True); cases.append(m)  # diagonal
    m = np.zeros((h, w), bool); m[:, 0] = True; m[0, :] = True; cases.append(m)  # touching two borders
    batch = np.stack(cases)
    d = distance_transform(batch, inside=inside, device=device)
    _close(d, edt_ref(batch, inside=inside))


def test_brute_force_agrees(device, rng):
    m = rng.random((4, 9, 11)) < 0.1
    d = distance_transform(m, device=device)
    for img, di in zip(m, d):
        _close(di, edt_brute(img))


def test_empty_and_full(device):
    z = np.zeros((3, 10, 12), np.uint8)
    z[1] = 1  # full image between two empty ones: the batch must not leak across images
    d = distance_transform(z, device=device)
    assert np.isinf(d[0]).all() and np.isinf(d[2]).all() and (d[1] == 0).all()
    di = distance_transform(z, inside=True, device=device)
    assert (di[0] == 0).all() and (di[2] == 0).all() and np.isinf(di[1]).all()
    assert distance_transform(np.ones((1, 1), bool), device=device)[0, 0] == 0
    assert np.isinf(distance_transform(np.zeros((1, 1), bool), device=device)[0, 0])


def test_mask_dtypes_equivalent(device, rng):
    m = rng.random((2, 33, 21)) < 0.1
    want = edt_ref(m)
    for a in (m, m.astype(np.uint8), m.astype(np.uint8) * 255, m.astype(np.float32) * 0.5, m.astype(np.int32) * -3):
        _close(distance_transform(a, device=device), want)


def test_4096_long_lines(device):
    row = np.zeros((1, 4096), np.uint8)
    row[0, 0] = 1
    d = distance_transform(row, device=device)
    assert d[0, -1] == 4095.0
    _close(d, edt_ref(row))
    col = np.zeros((2, 4096, 1), np.uint8)
    col[0, 4095, 0] = 1
    col[1, 17, 0] = 1
    d = distance_transform(col, device=device)
    _close(d, edt_ref(col))
    two = np.zeros((2, 4096), np.uint8)  # squared distances up to ~1.7e7: beyond float32's exact integers
    two[0, 0] = 1
    two[1, 4095] = 1
    _close(distance_transform(two, device=device), edt_ref(two))


def test_large_distances_precision(device, rng):
    # few sites in a big image: long envelopes with near-ties between parabolas
    m = np.zeros((2, 300, 200), bool)
    m[0, rng.integers(0, 300, 5), rng.integers(0, 200, 5)] = True
    m[1, 0, 0] = m[1, 299, 199] = m[1, 0, 199] = True
    _close(distance_transform(m, device=device), edt_ref(m))


@pytest.mark.parametrize("shape", [(1, 1, 1), (9, 1, 5), (12, 13, 14), (2, 7, 8, 9), (20, 16, 24)])
@pytest.mark.parametrize("inside", [False, True])
def test_3d_matches_scipy(device, rng, shape, inside):
    m = rng.random(shape) < 0.05
    d = distance_transform(m, ndim=3, inside=inside, device=device)
    assert d.dtype == np.float32 and d.shape == m.shape
    _close(d, edt_ref(m, ndim=3, inside=inside))


def test_3d_ball_inner_field(device):
    zz, yy, xx = np.mgrid[:21, :23, :25]
    ball = (zz - 10) ** 2 + (yy - 11) ** 2 + (xx - 12) ** 2 < 81
    d = distance_transform(ball, ndim=3, inside=True, device=device)
    _close(d, edt_ref(ball, ndim=3, inside=True))
    assert d[10, 11, 12] == pytest.approx(9.0, abs=TOL)
    assert np.isinf(distance_transform(np.zeros((3, 4, 5)), ndim=3, device=device)).all()


@pytest.mark.parametrize("inside", [False, True])
def test_feature_transform_2d(device, rng, inside):
    m = rng.random((3, 41, 29)) < 0.03
    m[2] = False  # empty image -> -1 indices
    d, idx = distance_transform(m, inside=inside, return_indices=True, device=device)
    assert idx.dtype == np.int32 and idx.shape == m.shape + (2,)
    _close(d, edt_ref(m, inside=inside))
    _check_indices(m, d, idx, 2, inside=inside)


def test_feature_transform_3d(device, rng):
    m = rng.random((2, 11, 12, 13)) < 0.02
    d, idx = distance_transform(m, ndim=3, return_indices=True, device=device)
    assert idx.shape == m.shape + (3,)
    _check_indices(m, d, idx, 3)


def test_feature_check_detects_wrong_index(device, rng):
    # negative control: the index check must fail on a perturbed feature map
    m = rng.random((1, 20, 20)) < 0.05
    d, idx = distance_transform(m, return_indices=True, device=device)
    bad = idx.copy()
    bad[0, 5, 5] = (bad[0, 5, 5] + 1) % 20
    with pytest.raises(AssertionError):
        _check_indices(m, d, bad, 2)


def test_warp_in_warp_out(device, rng):
    wp = _wp()
    m = rng.random((2, 30, 40)) < 0.05
    for dtype, arr in ((wp.uint8, m.astype(np.uint8)), (wp.bool, m), (wp.float32, m.astype(np.float32))):
        a = wp.array(arr, dtype=dtype, device=device)
        d = distance_transform(a)
        assert isinstance(d, wp.array) and d.dtype == wp.float32 and d.device == a.device and d.shape == a.shape
        _close(d.numpy(), edt_ref(m))
    d, idx = distance_transform(wp.array(m.astype(np.uint8), device=device), return_indices=True)
    assert isinstance(idx, wp.array) and idx.shape == m.shape + (2,)
    _check_indices(m, d.numpy(), idx.numpy(), 2)


def test_plan_reuse(device, rng):
    wp = _wp()
    plan = DistanceTransform((3, 25, 19), return_indices=True, device=device)
    for _ in range(3):
        m = rng.random((3, 25, 19)) < rng.uniform(0.01, 0.3)
        d, idx = plan.run(wp.array(m.astype(np.uint8), device=device))
        assert d is plan.distance and idx is plan.indices
        _close(d.numpy(), edt_ref(m))
        _check_indices(m, d.numpy(), idx.numpy(), 2)


def test_plan_graph_capture(device, rng):
    wp = _wp()
    dev = wp.get_device(device)
    if not dev.is_cuda:
        pytest.skip("CUDA graph capture needs a CUDA device")
    shape = (4, 100, 90)
    plan = DistanceTransform(shape, device=device)
    masks = wp.zeros(shape, dtype=wp.uint8, device=device)
    plan.run(masks)  # compile outside the capture
    with wp.ScopedCapture(device=dev) as cap:
        plan.run(masks)
    m = rng.random(shape) < 0.02
    masks.assign(m.astype(np.uint8))
    wp.capture_launch(cap.graph)
    _close(plan.distance.numpy(), edt_ref(m))


def test_bad_inputs(device):
    wp = _wp()
    with pytest.raises(ShapeError, match=r"masks.*\(H, W\) or \(K, H, W\).*got \(5\)"):
        distance_transform(np.zeros(5), device=device)
    with pytest.raises(ShapeError, match="masks"):
        distance_transform(np.zeros((2, 3, 4, 5)), device=device)
    with pytest.raises(ShapeError, match="masks"):
        distance_transform(np.zeros((2, 3)), ndim=3, device=device)
    with pytest.raises(ShapeError, match="ndim"):
        distance_transform(np.zeros((2, 3)), ndim=4, device=device)
    with pytest.raises(ShapeError, match="non-empty"):
        distance_transform(np.zeros((0, 3)), device=device)
    with pytest.raises(ShapeError, match="4096"):
        distance_transform(np.zeros((1, 4097), np.uint8), device=device)
    with pytest.raises(WarpfitError, match="dtype"):
        distance_transform(np.array([["a", "b"]]), device=device)
    with pytest.raises(ShapeError, match="method"):
        DistanceTransform((2, 8, 9), method="bands", device=device)
    plan = DistanceTransform((2, 8, 9), device=device)
    with pytest.raises(ShapeError, match=r"expects shape \(2, 8, 9\) but got \(2, 9, 8\)"):
        plan.run(wp.zeros((2, 9, 8), dtype=wp.uint8, device=device))
    with pytest.raises(ShapeError, match="warp.array"):
        plan.run(np.zeros((2, 8, 9)))
    with pytest.raises(ShapeError, match="observed_masks"):
        silhouette_cost(np.zeros((2, 8, 9)), np.zeros((2, 8, 8)), device=device)
    with pytest.raises(ShapeError, match="delta"):
        silhouette_cost(np.zeros((2, 8, 9)), np.zeros((2, 8, 9)), delta="x", device=device)


@pytest.mark.parametrize("delta", [1.5, 1.0, 2.0])
def test_silhouette_cost_matches_numpy(device, rng, delta):
    mm = np.stack([_ellipses(50, 40, rng) for _ in range(4)])
    om = np.stack([_ellipses(50, 40, rng) for _ in range(4)])
    total, per = silhouette_cost(mm, om, delta=delta, device=device)
    want_total, want_per = silhouette_cost_ref(mm, om, delta)
    assert per.shape == (4,)
    np.testing.assert_allclose(per, want_per, rtol=1e-5)
    assert total == pytest.approx(want_total, rel=1e-5)
    # the cost is symmetric in its two arguments, and 0 for identical masks
    t2, _ = silhouette_cost(om, mm, delta=delta, device=device)
    assert t2 == pytest.approx(total, rel=1e-6)
    assert silhouette_cost(mm, mm, delta=delta, device=device)[0] == 0.0


def test_silhouette_cost_empty_masks(device, rng):
    a = _ellipses(30, 30, rng)
    a[0, 0] = True
    z = np.zeros_like(a)
    mm = np.stack([z, a, z, a])
    om = np.stack([z, z, a, a])
    total, per = silhouette_cost(mm, om, device=device)
    assert per[0] == 0.0  # both empty
    assert math.isinf(per[1]) and math.isinf(per[2])  # exactly one empty
    assert per[3] == 0.0
    assert math.isinf(total)
    _, want = silhouette_cost_ref(mm, om)
    np.testing.assert_array_equal(per, want)


def test_silhouette_cost_warp_arrays_and_2d(device, rng):
    wp = _wp()
    mm = _ellipses(40, 30, rng)
    om = _ellipses(40, 30, rng)
    want, _ = silhouette_cost_ref(mm, om)
    total, per = silhouette_cost(wp.array(mm.astype(np.uint8), device=device),
                                 wp.array(om.astype(np.uint8) * 255, device=device))
    assert per.shape == (1,) and total == pytest.approx(want, rel=1e-5)


def test_methods_agree(device, rng):
    # the pba kernels (CUDA default) and the per-line kernels (CPU default), on any device
    wp = _wp()
    for trial in range(12):
        nd = 2 if trial % 3 else 3
        shape = tuple(int(s) for s in rng.integers(1, 30, size=nd + int(rng.integers(0, 2))))
        m = rng.random(shape) < rng.choice([0.002, 0.03, 0.3])
        inside = bool(trial % 2)
        want = edt_ref(m, ndim=nd, inside=inside)
        for method in ("lines", "pba"):
            plan = DistanceTransform(shape, ndim=nd, inside=inside, return_indices=True, method=method,
                                     device=device)
            d, idx = plan.run(wp.array(m.astype(np.uint8), device=device))
            _close(d.numpy(), want)
            _check_indices(m, d.numpy(), idx.numpy().reshape(shape + (nd,)), nd, inside=inside)


def test_auto_method_by_device(device):
    wp = _wp()
    plan = DistanceTransform((2, 8, 9), device=device)
    assert plan.method == ("pba" if wp.get_device(device).is_cuda else "lines")


def test_pba_long_lines(device, rng):
    # lines longer than a band (BAND = 32): the banded 3D middle pass (a part-filled last band) and a
    # 4096-element last pass (beyond TILE_LINE: banded too)
    wp = _wp()
    m = np.zeros((3, 300, 200), np.uint8)
    m[0, rng.integers(0, 300, 4), rng.integers(0, 200, 4)] = 1
    m[1, 150:160, 20:25] = 1
    m[2] = rng.random((300, 200)) < 0.4
    plan = DistanceTransform(m.shape, method="pba", device=device)
    _close(plan.run(wp.array(m, device=device)).numpy(), edt_ref(m))
    row = np.zeros((1, 4096), np.uint8)
    row[0, 4000] = 1
    plan = DistanceTransform(row.shape, method="pba", device=device)
    _close(plan.run(wp.array(row, device=device)).numpy(), edt_ref(row))
    vol = rng.random((2, 9, 70, 45)) < 0.01
    vol[1, :, :40] = False  # the first bands of the middle pass with no site: the argmin comes from beyond
    for inside in (False, True):
        plan = DistanceTransform(vol.shape, ndim=3, inside=inside, return_indices=True, method="pba", device=device)
        d, idx = plan.run(wp.array(vol.astype(np.uint8), device=device))
        _close(d.numpy(), edt_ref(vol, ndim=3, inside=inside))
        _check_indices(vol, d.numpy(), idx.numpy().reshape(vol.shape + (3,)), 3, inside=inside)


def test_pba_line_limit(device, rng):
    # the shared-memory pass holds lines up to TILE_LINE; longer lines fall back to the banded pass
    from warpfit.kernels.distance import TILE_LINE

    wp = _wp()
    for w, tiled in ((TILE_LINE, True), (TILE_LINE + 1, False), (1, True)):
        m = rng.random((2, 5, w)) < 0.01
        m[0, 0, -1] = True  # a site on the last column: the band-start search at n - 1
        for inside in (False, True):
            plan = DistanceTransform(m.shape, inside=inside, return_indices=True, method="pba", device=device)
            assert plan._tile_last == tiled
            d, idx = plan.run(wp.array(m.astype(np.uint8), device=device))
            _close(d.numpy(), edt_ref(m, inside=inside))
            _check_indices(m, d.numpy(), idx.numpy(), 2, inside=inside)


@pytest.mark.parametrize("h", [1, 7, 255, 1023, 1024, 1025, 1100])
def test_column_words_line_limit(device, rng, h):
    # pba: the first pass (along the outermost spatial axis) runs in one kernel for lines of up to 1024
    # (edt_column_words), longer ones on the chunk kernels; all lanes of a block run on the CPU too
    # (enable_cpu_blocks)
    from warpfit.kernels.distance import COL_SEGS, COL_WORDS

    wp = _wp()
    m = rng.random((2, h, 37)) < 0.004  # 74 lines: the last block of 32 is part-filled
    m[0, :, 3] = False  # a column with no site
    m[0, h - 1, 5] = m[0, 0, 6] = True  # sites on the first and last rows
    m[1, :, 7] = True  # a column full of sites
    old = wp.config.enable_cpu_blocks
    wp.config.enable_cpu_blocks = True
    try:
        for inside in (False, True):
            plan = DistanceTransform(m.shape, inside=inside, return_indices=True, method="pba", device=device)
            assert plan._column_words == (h <= COL_SEGS * COL_WORDS * 32)
            d, idx = plan.run(wp.array(m.astype(np.uint8), device=device))
            _close(d.numpy(), edt_ref(m, inside=inside))
            _check_indices(m, d.numpy(), idx.numpy(), 2, inside=inside)
    finally:
        wp.config.enable_cpu_blocks = old


def test_silhouette_cost_plan_reuse_and_capture(device, rng):
    from warpfit.ops import SilhouetteCost

    wp = _wp()
    om = np.stack([_ellipses(40, 36, rng) for _ in range(3)])
    cost = SilhouetteCost(om, device=device)
    masks = wp.zeros(om.shape, dtype=wp.uint8, device=device)
    for _ in range(2):
        mm = np.stack([_ellipses(40, 36, rng) for _ in range(3)])
        masks.assign(mm.astype(np.uint8))
        cost.run(masks)
        total, per = cost.result()
        want_total, want_per = silhouette_cost_ref(mm, om)
        np.testing.assert_allclose(per, want_per, rtol=1e-5)
    dev = wp.get_device(device)
    if dev.is_cuda:
        with wp.ScopedCapture(device=dev) as cap:
            cost.run(masks)
        mm = np.stack([_ellipses(40, 36, rng) for _ in range(3)])
        masks.assign(mm.astype(np.uint8))
        wp.capture_launch(cap.graph)
        np.testing.assert_allclose(cost.result()[1], silhouette_cost_ref(mm, om)[1], rtol=1e-5)


def test_pba_all_lanes(device, rng):
    # The shared-memory passes split each line between the threads of a block. On the CPU a block normally runs
    # one lane; wp.config.enable_cpu_blocks runs all of them (fibers), so the cross-thread hand-offs (shared
    # tiles, cooperative scatters) are exercised here as on a GPU.
    wp = _wp()
    yy, xx = np.mgrid[:41, :45]
    ring = np.abs(np.hypot(yy - 20, xx - 22) - 15) < 0.6  # all sites near-equidistant: wide envelopes
    cases = [ring[None], rng.random((3, 37, 300)) < 0.01, rng.random((5, 7, 9)) < 0.3, np.zeros((1, 3, 4), bool),
             _ellipses(33, 130, rng)[None], rng.random((4, 9, 11, 13)) < 0.05]
    old = wp.config.enable_cpu_blocks
    wp.config.enable_cpu_blocks = True
    try:
        for i, m in enumerate(cases):
            nd = 3 if m.ndim == 4 else 2
            inside = bool(i % 2)
            plan = DistanceTransform(m.shape, ndim=nd, inside=inside, return_indices=True, method="pba",
                                     device=device)
            assert plan._tile_last
            d, idx = plan.run(wp.array(m.astype(np.uint8), device=device))
            _close(d.numpy(), edt_ref(m, ndim=nd, inside=inside))
            _check_indices(m, d.numpy(), idx.numpy().reshape(m.shape + (nd,)), nd, inside=inside)
    finally:
        wp.config.enable_cpu_blocks = old


def _pba_cases(rng, w):
    """Masks of width w for the parallel-banding pass: sites that the band merges must drop or keep."""
    h = 5
    yy, xx = np.mgrid[:h, :w]
    one = np.zeros((h, w), bool)
    one[int(rng.integers(0, h)), int(rng.integers(0, w))] = True  # one pixel
    corners = np.zeros((h, w), bool)
    corners[0, 0] = corners[h - 1, w - 1] = True  # borders, farthest apart
    far = np.zeros((h, w), bool)
    far[0, :] = True
    far[h - 1, w // 2] = True  # one near site dominating many bands of a line of equal far ones
    ring = np.abs(np.hypot(yy - h / 2, xx - w / 2) - min(h, w) / 3) < 0.7  # many equidistant sites
    checker = ((yy // 2 + xx // 3) % 2) == 0  # ties between parabolas everywhere
    return np.stack([one, corners, far, ring | (rng.random((h, w)) < 0.01), checker,
                     rng.random((h, w)) < 0.4, np.zeros((h, w), bool), np.ones((h, w), bool)])


@pytest.mark.parametrize("w", [1, 2, 31, 32, 33, 65, 1023, 1024])
def test_pba_all_lanes_edge_cases(device, rng, w):
    # method="pba" on all lanes of a block (see test_pba_all_lanes): band lengths from 1 up, bands past the
    # line end, an odd number of lines (a half-empty last block), empty and full images, both directions
    wp = _wp()
    m = _pba_cases(rng, w)[:7]  # 7 images x 5 lines = 35 lines: the last block holds one line
    old = wp.config.enable_cpu_blocks
    wp.config.enable_cpu_blocks = True
    try:
        for inside in (False, True):
            plan = DistanceTransform(m.shape, inside=inside, return_indices=True, method="pba", device=device)
            assert plan._tile_last
            d, idx = plan.run(wp.array(m.astype(np.uint8), device=device))
            _close(d.numpy(), edt_ref(m, inside=inside))
            _check_indices(m, d.numpy(), idx.numpy(), 2, inside=inside)
        full = _pba_cases(rng, w)[-2:]  # empty and full images
        plan = DistanceTransform(full.shape, method="pba", device=device)
        d = plan.run(wp.array(full.astype(np.uint8), device=device)).numpy()
        assert np.isinf(d[0]).all() and (d[1] == 0).all()
    finally:
        wp.config.enable_cpu_blocks = old


def test_pba_brute_force_and_1x1(device, rng):
    wp = _wp()
    old = wp.config.enable_cpu_blocks
    wp.config.enable_cpu_blocks = True
    try:
        m = rng.random((3, 9, 70)) < 0.03
        d = DistanceTransform(m.shape, method="pba", device=device).run(wp.array(m.astype(np.uint8), device=device))
        for img, di in zip(m, d.numpy()):
            _close(di, edt_brute(img))
        for v in (0, 1):
            one = np.full((1, 1), v, np.uint8)
            d = DistanceTransform(one.shape, method="pba", device=device).run(wp.array(one, device=device))
            assert d.numpy()[0, 0] == (0.0 if v else np.inf)
    finally:
        wp.config.enable_cpu_blocks = old
