"""Hull skeleton (warpfit.hull.skeleton): voxelised stick figures with known joints, a small synthetic capture,
the candidate / mirror / score_fn contract, hull_skeleton.json and input errors. CPU, volumes <= 64^3."""

import json

import numpy as np
import pytest

from ref_skeleton import POSES, Grid, posed_points, rot, voxelise
from warpfit.errors import InputError, ShapeError
from warpfit.hull.skeleton import (
    extract_skeleton, inside_distance, medial_spheres, skeleton_to_json, write_hull_skeleton,
)
from warpfit.hull.template import CANONICAL, NAMES, default_template

TPL = default_template()


def _err(points: dict, gt: dict, names=CANONICAL) -> np.ndarray:
    return np.array([np.linalg.norm(np.asarray(points[n]) - gt[n]) for n in names])


@pytest.fixture(scope="module")
def figures():
    """(pose, yaw) -> (grid, gt points, result), computed once for the module (~0.3 s each)."""
    out = {}
    for pose, yaw in [("apose", 0), ("tpose", 30), ("arms_down", -20), ("arm_raised", 60),
                      ("elbows_bent", 110), ("walking", -75), ("crouch", 160)]:
        gt = posed_points(pose, yaw_deg=yaw, offset=(0.2, -0.1, 0.0))
        grid = voxelise(gt, 64)
        out[pose] = (grid, gt, extract_skeleton(grid, template=TPL))
    return out


@pytest.mark.parametrize("pose", ["apose", "tpose", "arms_down", "arm_raised", "elbows_bent", "walking", "crouch"])
def test_figure_joints_recovered(figures, pose):
    """The first candidate (toes forward) lands on the figure's joints: 3 cm voxels, so a few cm."""
    _grid, gt, res = figures[pose]
    e = _err(res.joints, gt)
    assert e.mean() < 0.05, f"{pose}: mean error {e.mean():.3f} m"
    assert e.max() < 0.12, f"{pose}: max error {e.max():.3f} m at {CANONICAL[int(np.argmax(e))]}"
    # its mirror is the wrong assignment (the figures' toes point forward): far worse
    mirror = res.candidates[res.candidate_info[res.chosen]["mirror_of"]]
    assert _err(mirror, gt).mean() > 2 * e.mean()


def test_candidates_and_mirrors(figures):
    _grid, gt, res = figures["walking"]
    assert len(res.candidates) >= 2 and len(res.candidates) % 2 == 0
    assert len(res.candidate_info) == len(res.candidates)
    for i, info in enumerate(res.candidate_info):
        j = info["mirror_of"]
        assert res.candidate_info[j]["mirror_of"] == i and j != i
        a, b = res.candidates[i], res.candidates[j]
        assert set(a) == set(NAMES)
        for n in NAMES:  # the same positions, left and right names exchanged
            m = n.replace("left_", "@").replace("right_", "left_").replace("@", "right_")
            np.testing.assert_allclose(a[n], b[m])
    assert res.chosen_by == "embedding" and res.chosen == 0
    assert set(res.joints) == set(CANONICAL)


def test_score_fn_decides(figures):
    """score_fn sees canonical joints of every candidate and the lowest score wins."""
    grid, gt, _ = figures["tpose"]
    seen = []

    def prefer_mirror(joints):  # lower when the left wrist sits where the true right wrist is
        seen.append(set(joints))
        return float(np.linalg.norm(joints["left_wrist"] - gt["right_wrist"]))

    res = extract_skeleton(grid, template=TPL, score_fn=prefer_mirror)
    assert res.chosen_by == "score_fn"
    assert all(s == set(CANONICAL) for s in seen) and len(seen) == len(res.candidates)
    assert np.linalg.norm(res.joints["left_wrist"] - gt["right_wrist"]) < 0.06
    scores = [c["score"] for c in res.candidate_info]
    assert res.chosen == int(np.argmin(scores))
    # and a score that favours the truth picks the true assignment
    res2 = extract_skeleton(grid, template=TPL, score_fn=lambda j: float(_err(j, gt).mean()))
    assert _err(res2.joints, gt).mean() < 0.05


def test_arms_touching_the_torso():
    """Arms hanging against the torso fuse with it: no hand tips. The searched-arms candidate finds them
    (and a score_fn can pick it); without that search no candidate is right (negative control)."""
    gt = posed_points({"left_shoulder": rot((0, 1, 0), 38), "right_shoulder": rot((0, 1, 0), -38)}, yaw_deg=25)
    grid = voxelise(gt, 64)
    res = extract_skeleton(grid, template=TPL)
    errs = [_err(c, gt).mean() for c in res.candidates]
    searched = [i for i, ci in enumerate(res.candidate_info) if ci["arms"] == "searched_arms"]
    assert searched and min(errs[i] for i in searched) < 0.05, errs
    picked = extract_skeleton(grid, template=TPL, score_fn=lambda j: float(_err(j, gt).mean()))
    assert picked.candidate_info[picked.chosen]["arms"] == "searched_arms"
    without = extract_skeleton(grid, template=TPL, virtual_arms=False)
    best_searched = min(errs[i] for i in searched)
    assert min(_err(c, gt).mean() for c in without.candidates) > max(0.07, 1.5 * best_searched)


def test_one_arm_against_the_torso():
    """One arm raised (a hand tip), the other hanging against the torso (no tip of its own): a candidate
    keeps the raised arm from its tip and searches the hanging one (``searched_right_arm``), finding its
    wrist; without the arm search no candidate does (negative control)."""
    gt = posed_points({"left_shoulder": rot((0, 1, 0), -125), "right_shoulder": rot((0, 1, 0), -38)}, yaw_deg=20)
    grid = voxelise(gt, 64)
    res = extract_skeleton(grid, template=TPL)
    wrist = [float(np.linalg.norm(c["right_wrist"] - gt["right_wrist"])) for c in res.candidates]
    hybrid = [i for i, ci in enumerate(res.candidate_info) if ci["arms"] == "searched_right_arm"]
    assert hybrid, [ci["arms"] for ci in res.candidate_info]
    best = min(hybrid, key=lambda i: wrist[i])
    assert wrist[best] < 0.06, wrist
    assert _err(res.candidates[best], gt).mean() < 0.07
    without = extract_skeleton(grid, template=TPL, virtual_arms=False)
    assert min(float(np.linalg.norm(c["right_wrist"] - gt["right_wrist"])) for c in without.candidates) > 0.2


def test_candidates_are_distinct(figures):
    """Near-duplicate candidates (canonical joints within dedupe_m on average) are dropped, mirrors aside;
    dedupe_m=0 keeps them (the same labelling families then repeat)."""
    from warpfit.hull.template import CANONICAL as C

    grid, _gt, res = figures["arms_down"]

    def mean_d(a, b):
        return float(np.mean([np.linalg.norm(a[n] - b[n]) for n in C]))

    for i in range(len(res.candidates)):
        for j in range(i):
            if res.candidate_info[i]["mirror_of"] != j:
                assert mean_d(res.candidates[i], res.candidates[j]) >= 0.02
    every = extract_skeleton(grid, template=TPL, dedupe_m=0.0)
    assert len(every.candidates) >= len(res.candidates)


def _grad_check(fun, v, h=1e-4):
    """(max |analytic - central difference| / max |central difference|, analytic, numeric) of
    fun(v) -> (E, grad)."""
    g = fun(v)[1]
    num = np.array([(fun(v + h * e)[0] - fun(v - h * e)[0]) / (2 * h) for e in np.eye(len(v))])
    return float(np.abs(g - num).max() / max(np.abs(num).max(), 1e-12)), g, num


@pytest.mark.parametrize("fixed_arms", [False, True, ("right",)])
def test_refine_gradient(rng, fixed_arms):
    """The refinement energy's analytic gradient (bones, symmetry, centring, inside, midpoints, shoulder
    height on the spine, tips, scale) against float64 central differences on a smooth random field, with
    a negative control: dropping the shoulder-height term's gradient (or any one coordinate) fails."""
    from scipy import ndimage

    from warpfit.hull.embedding import IDX, refine_objective

    dist = ndimage.gaussian_filter(rng.uniform(0.0, 6.0, (24, 24, 24)), 3.0) + 1.0
    vs = 0.1
    x0 = (TPL.positions - TPL.positions.mean(0)) / vs + 12.0 + rng.normal(0.0, 0.4, TPL.positions.shape)
    fun, v0 = refine_objective(x0, 0.05, TPL, dist, vs, fixed_arms=fixed_arms)
    v = v0 + rng.normal(0.0, 0.2, v0.shape)
    rel, g, num = _grad_check(fun, v)
    # a fixed arm is not optimised: its coordinates get no gradient (the energy may still depend on them)
    sides = ("left", "right") if fixed_arms is True else (fixed_arms or ())
    frozen = np.zeros(len(v), bool)
    for sd in sides:
        for n in ("shoulder", "elbow", "wrist", "hand"):
            frozen[3 * IDX[f"{sd}_{n}"]:3 * IDX[f"{sd}_{n}"] + 3] = True
    assert np.all(g[frozen] == 0)
    num = np.where(frozen, 0.0, num)
    rel = float(np.abs(g - num).max() / np.abs(num).max())
    assert rel < 1e-4, rel
    # negative control 1: the same check flags a gradient with one coordinate wrong
    bad = g.copy()
    k = 3 * IDX["pelvis"] + 2
    bad[k] += 0.05 * np.abs(num).max()
    assert np.abs(bad - num).max() / np.abs(num).max() > 1e-2
    # negative control 2: the shoulder-height term matters (moving a free shoulder along the spine changes E
    # beyond what the other terms explain): its gradient is not zero
    if fixed_arms is not True:
        i_s = 3 * IDX["left_shoulder"] + 2
        assert abs(num[i_s]) > 1e-3


def test_tight_hull_recarves_a_coarse_hull():
    """A 4-camera carve's automatic box spans the camera ring: tight_hull carves the body's box again
    (finer voxels, the body still inside); a hull already fine enough is returned as it is."""
    from warpfit.ops import carve
    from warpfit.hull.skeleton import tight_hull
    from warpfit.synth import make_capture

    cap = make_capture(seed=11, cameras=4, size=192, pose="apose")
    masks = cap.masks[0]
    coarse = carve(masks, cap.cameras, resolution=48, min_views=3)
    tight = tight_hull(coarse, masks, cap.cameras)
    assert tight is not coarse
    assert tight.voxel_size < 0.7 * coarse.voxel_size
    assert max(tight.occupancy.shape) == max(coarse.occupancy.shape)
    # every true joint lies in (or within a voxel of) the re-carved hull
    occ = tight.occupancy > 0
    for n, p in cap.gt[0].joints.items():
        i = np.round((np.asarray(p) - tight.origin) / tight.voxel_size).astype(int)[::-1]  # z, y, x
        lo, hi = np.maximum(i - 1, 0), i + 2
        assert occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]].any(), n
    # already fine (the threshold below the blob's extent): unchanged; extract_skeleton reports it
    assert tight_hull(tight, masks, cap.cameras, min_voxels=8) is tight
    res = extract_skeleton(coarse, masks=masks, cameras=cap.cameras)
    assert res.diagnostics["recarved"] is True
    assert abs(res.diagnostics["voxel_size"] - tight.voxel_size) < 1e-9


def test_other_up_direction():
    """The same figure with y as up (no floor clipping) gives the same joints."""
    gt = posed_points("elbows_bent", yaw_deg=20)
    grid = voxelise(gt, 64)
    # world (x, y, z) -> (x, -z, y): up becomes +y; occupancy [z, y, x] -> [z', y', x'] = [-y, z, x]
    occ = np.ascontiguousarray(grid.occupancy.transpose(1, 0, 2)[::-1])
    ny = grid.occupancy.shape[1]
    o = grid.origin
    origin = np.array([o[0], -(o[1] + (ny - 1) * grid.voxel_size), o[2]])
    turned = Grid(occ, np.array([origin[0], o[2], origin[1]]), grid.voxel_size)
    gt_t = {n: np.array([p[0], p[2], -p[1]]) for n, p in gt.items()}
    res = extract_skeleton(turned, up=(0, 1, 0), template=TPL, floor=None)
    e = _err(res.joints, gt_t)
    assert e.mean() < 0.05, e


def test_synthetic_capture_small():
    """A real (model) body: 8 cameras of 256 px, 64^3 hull; some candidate within 9 cm on average."""
    from warpfit.ops import carve
    from warpfit.synth import make_capture

    cap = make_capture(seed=3, cameras=8, size=256, pose="apose")
    grid = carve(cap.masks[0], cap.cameras, resolution=64)
    res = extract_skeleton(grid)
    gt = cap.gt[0].joints
    best = min(_err(c, gt).mean() for c in res.candidates)
    assert best < 0.09, best


def test_inside_distance_matches_scipy(rng):
    from scipy import ndimage

    occ = np.zeros((13, 11, 9), bool)
    occ[2:-2, 2:-2, 2:-2] = rng.random((9, 7, 5)) < 0.8
    d = inside_distance(occ)
    np.testing.assert_allclose(d, ndimage.distance_transform_edt(occ), atol=1e-4)
    assert np.all(d[~occ] == 0)


def _seg_dist_reference(p, a, b):
    """Brute force: the nearest of 2001 points along each segment, then one exact step (the clamped
    projection), in float64."""
    out = np.empty((len(p), len(a)))
    for j in range(len(a)):
        ab = b[j] - a[j]
        t = np.clip(((p - a[j]) @ ab) / float(ab @ ab), 0.0, 1.0) if ab @ ab > 0 else np.zeros(len(p))
        out[:, j] = np.linalg.norm(p - (a[j] + t[:, None] * ab), axis=1)
        samples = a[j] + np.linspace(0.0, 1.0, 2001)[:, None] * ab
        coarse = np.linalg.norm(p[:, None] - samples[None], axis=2).min(1)
        assert np.all(out[:, j] <= coarse + 1e-9)  # the projection is never worse than sampling
    return out


def test_segment_distances_match_brute_force(rng):
    """arm_search._seg_dist (expanded squares, two matrix products) against a per-segment projection:
    random points and segments, degenerate (zero-length) segments, points on a segment, its ends and
    beyond them; a negative control (unclamped projection) fails the same check."""
    from warpfit.hull.arm_search import _seg_dist

    a = rng.uniform(0.0, 64.0, (37, 3))
    b = a + rng.normal(0.0, 8.0, a.shape)
    b[:3] = a[:3]  # zero length
    p = rng.uniform(-8.0, 72.0, (53, 3))
    p[0], p[1], p[2] = a[5], b[6], 0.3 * a[7] + 0.7 * b[7]  # on segments
    p[3] = b[8] + 2.0 * (b[8] - a[8])  # beyond an end
    ref = _seg_dist_reference(p, a, b)
    got = _seg_dist(p, a, b)
    assert got.shape == (53, 37)
    assert np.abs(got - ref).max() < 1e-6
    assert got[0, 5] < 1e-6 and got[1, 6] < 1e-6 and got[2, 7] < 1e-6
    # negative control: distances to the infinite lines differ from the segments' beyond the ends
    ab = b[8] - a[8]
    line = np.linalg.norm(np.cross(p[3] - a[8], ab)) / np.linalg.norm(ab)
    assert abs(line - ref[3, 8]) > 1.0


def test_sample_field_matches_scipy_and_its_gradient(rng):
    """medial.sample_field: trilinear samples of the zero-padded field equal scipy's order-1
    map_coordinates (mode grid-constant) inside, across the borders and outside an odd-sized grid; the
    gradient equals float64 central differences away from cell faces; a gradient with two axes swapped fails."""
    from scipy import ndimage

    from warpfit.hull.medial import sample_field

    field = rng.normal(size=(5, 7, 9))
    pts = rng.uniform(-1.5, 10.5, (400, 3))  # x, y, z voxel; some beyond every face
    pts[:3] = [[0.0, 0.0, 0.0], [8.0, 6.0, 4.0], [8.5, 6.5, 4.5]]  # corners, half a voxel outside
    ref = ndimage.map_coordinates(field, pts[:, ::-1].T, order=1, mode="grid-constant", cval=0.0)
    assert np.abs(sample_field(field, pts) - ref).max() < 1e-12
    val, g = sample_field(field, pts, grad=True)
    assert np.abs(val - ref).max() < 1e-12
    inner = rng.uniform(0.0, 8.0, (200, 3))
    inner = np.floor(inner) + rng.uniform(0.05, 0.95, inner.shape)  # off the kinks of the interpolant
    _, g = sample_field(field, inner, grad=True)
    h = 1e-6
    num = np.stack([(sample_field(field, inner + h * e) - sample_field(field, inner - h * e)) / (2 * h)
                    for e in np.eye(3)], axis=1)
    scale = np.abs(num).max()
    assert np.abs(g - num).max() / scale < 1e-6
    assert np.abs(g[:, [1, 0, 2]] - num).max() / scale > 1e-2  # negative control


def test_arm_coverage_drops_only_a_constant(rng):
    """arm_search._arm_coverage leaves out medial spheres that no arm configuration can change: its cost
    differs from the brute-force sum over all spheres by one constant, so the chosen configuration is the
    same; a negative control (spheres dropped by a wrong rule) changes more than a constant."""
    from warpfit.hull.arm_search import _arm_coverage, _seg_dist

    centres = rng.uniform(0.0, 60.0, (300, 3))
    radii = rng.uniform(0.5, 4.0, 300)
    d_rest = rng.uniform(0.0, 30.0, 300)
    sh = np.array([30.0, 30.0, 40.0])
    lengths = np.array([9.0, 8.0, 3.0])
    C = 50
    pts = np.empty((C, 4, 3))
    pts[:, 0] = sh
    for k in range(3):
        d = rng.normal(size=(C, 3))
        pts[:, k + 1] = pts[:, k] + lengths[k] * d / np.linalg.norm(d, axis=1, keepdims=True)
    margin = 1.0

    def brute(keep):
        seg = _seg_dist(centres[keep], pts[:, :-1].reshape(-1, 3), pts[:, 1:].reshape(-1, 3)).reshape(-1, C, 3)
        d = np.minimum(d_rest[keep, None], seg.min(2))
        r = radii[keep, None]
        return (r * np.maximum(0.0, d - r - margin) ** 2).sum(0)

    full = brute(np.ones(300, bool))
    got = _arm_coverage(pts, centres, radii, d_rest, margin)
    diff = full - got
    assert np.ptp(diff) < 1e-9 * max(1.0, np.abs(full).max())
    assert np.ptp(full) > 1.0  # the configurations differ
    assert int(np.argmin(got)) == int(np.argmin(full))
    # negative control: dropping the spheres the rest leaves unexplained changes the ranking's differences
    wrong = brute(d_rest - radii - margin <= 0)
    assert np.ptp(full - wrong) > 1e-3


def test_medial_spheres_of_a_ball():
    z, y, x = np.mgrid[:31, :31, :31]
    ball = (x - 15) ** 2 + (y - 15) ** 2 + (z - 15) ** 2 <= 10 ** 2
    c, r = medial_spheres(inside_distance(ball))
    np.testing.assert_allclose(c[0], [15, 15, 15])
    assert abs(r[0] - 11) < 1.01  # EDT to the nearest empty voxel
    assert np.all(r[1:] <= r[0])


def test_hull_skeleton_json(tmp_path, figures):
    _grid, _gt, res = figures["apose"]
    path = tmp_path / "f" / "hull_skeleton.json"
    path.parent.mkdir()
    write_hull_skeleton(path, res)
    doc = json.loads(path.read_text())
    assert set(CANONICAL) <= set(doc)
    for n in CANONICAL:
        np.testing.assert_allclose(doc[n], res.joints[n])
    meta = doc["_meta"]
    assert meta["candidates_considered"] == len(res.candidates) and meta["chosen"] == res.chosen
    assert skeleton_to_json(res)["_meta"]["chosen_by"] == "embedding"


def test_bad_inputs():
    with pytest.raises(InputError, match="occupancy"):
        extract_skeleton(object())
    with pytest.raises(ShapeError, match="occupancy"):
        extract_skeleton(Grid(np.zeros((4, 4), np.uint8), np.zeros(3), 0.01))
    with pytest.raises(InputError, match="empty"):
        extract_skeleton(Grid(np.zeros((8, 8, 8), np.uint8), np.zeros(3), 0.01))
    with pytest.raises(InputError, match="voxel_size"):
        extract_skeleton(Grid(np.ones((8, 8, 8), np.uint8), np.zeros(3), -1.0))
    with pytest.raises(InputError, match="arm_grid"):
        extract_skeleton(Grid(np.ones((8, 8, 8), np.uint8), np.zeros(3), 0.05), arm_grid="medium")
    # a lone box has no limbs: a clear error, not a made-up skeleton
    box = np.zeros((20, 20, 20), np.uint8)
    box[5:15, 5:15, 5:15] = 1
    with pytest.raises(InputError, match="extremities"):
        extract_skeleton(Grid(box, np.zeros(3), 0.05), floor=None)


def test_figure_helper_is_posed():
    """Guard the test helper itself: a pose moves the limbs it names and keeps bone lengths."""
    a = posed_points("apose")
    t = posed_points("tpose")
    assert t["left_wrist"][2] > a["left_wrist"][2] + 0.2
    for n in NAMES:
        p = TPL.point(n)
        assert np.isfinite(p).all()
    L = lambda pts, a_, b_: np.linalg.norm(pts[a_] - pts[b_])  # noqa: E731
    assert abs(L(a, "left_elbow", "left_wrist") - L(t, "left_elbow", "left_wrist")) < 1e-9
    assert np.allclose(rot((0, 0, 1), 90) @ [1, 0, 0], [0, 1, 0])
    assert set(POSES) >= {"apose", "tpose", "arms_down", "arm_raised", "elbows_bent", "walking", "crouch"}


def test_label_costs_ranks_every_labelling_and_reads_like_a_list():
    """label_costs over 9 extremities: every (head, hand pair, foot pair) once, costs ascending, each entry's
    cost and scale as the 'only=' path scores that labelling alone; the ranked sequence indexes, slices and
    iterates like the list it replaced."""
    import math

    from warpfit.hull.embedding import _labellings, label_costs

    rng = np.random.default_rng(3)
    E = 9
    P = rng.normal(0.0, 40.0, (E, 3))
    D = np.linalg.norm(P[:, None] - P[None], axis=2) + 1.0
    heights, branches = rng.uniform(0, 150, E), rng.uniform(0, 20, E)
    t = default_template()
    r = label_costs(D, heights, branches, t, 0.01, 160.0)
    items = list(r)
    assert len(r) == len(items) == E * math.comb(E - 1, 2) * math.comb(E - 3, 2)
    labs = [lab for _, _, lab in items]
    assert len(set((h, frozenset((a1, a2)), frozenset((f1, f2))) for h, a1, a2, f1, f2 in labs)) == len(labs)
    costs = [c for c, _, _ in items]
    assert costs == sorted(costs)
    for i in (0, 17, -1):
        c, s, lab = r[i]
        assert (c, s, lab) == items[i]
        alone = label_costs(D, heights, branches, t, 0.01, 160.0, only=lab)
        assert len(alone) == 1 and alone[0][2] == lab
        assert alone[0][0] == pytest.approx(c, rel=1e-12) and alone[0][1] == pytest.approx(s, rel=1e-12)
    assert r[3:40] == items[3:40] and r[::-7] == items[::-7] and r[-5:] == items[-5:]
    with pytest.raises(IndexError):
        r[len(r)]
    assert not _labellings(E).flags.writeable  # the cached table cannot be changed by a caller


def test_deferred_extraction_matches_and_runs_in_the_worker(figures, monkeypatch):
    """extract_skeleton(defer=True) computes the inside distance at once and returns the rest as a function
    (run in another thread it gives the same candidates); a tracked frame's skeletons_for_frame hands it to the
    worker (PendingSkeleton) and resolve_skeleton returns the same result; a failing host part gives None with
    one warning; an empty hull still fails at once."""
    import os
    import types
    import warnings
    from concurrent.futures import ThreadPoolExecutor

    import warpfit.runtime as RT
    from warpfit.hull import frame_skeletons as FS

    grid, _gt, ref = figures["arms_down"]
    job = extract_skeleton(grid, template=TPL, defer=True)
    assert callable(job)
    with ThreadPoolExecutor(1) as pool:
        got = pool.submit(job).result()
    assert len(got.candidates) == len(ref.candidates)
    for a, b in zip(got.candidates, ref.candidates):
        for n in NAMES:
            np.testing.assert_array_equal(a[n], b[n])
    sks = FS.skeletons_for_frame(grid, None, recarve="both", first=False)
    assert len(sks) == 1 and isinstance(sks[0], FS.PendingSkeleton)
    res = FS.resolve_skeleton(sks[0], 3)
    assert res.joints.keys() == set(CANONICAL)
    assert FS.resolve_skeleton(res, 3) is res
    # a host part that fails (too few extremities): None, warned once however often it is resolved
    pending = FS.PendingSkeleton(lambda: (_ for _ in ()).throw(InputError("visual hull: found 3 extremities")))
    with pytest.warns(UserWarning, match="frame 000007: hull skeleton failed"):
        assert FS.resolve_skeleton(pending, 7) is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert FS.resolve_skeleton(pending, 7) is None
    empty = Grid(np.zeros_like(grid.occupancy), grid.origin, grid.voxel_size)
    with pytest.raises(InputError, match="empty occupancy"):
        extract_skeleton(empty, template=TPL, defer=True)
    # a forked child (another process id) gets its own worker: the parent's thread does not exist there
    parent = RT._WORKERS[(os.getpid(), "skeleton")]
    monkeypatch.setattr(RT, "os", types.SimpleNamespace(getpid=lambda: -1))
    try:
        assert FS.resolve_skeleton(FS.PendingSkeleton(lambda: 42), 0) == 42
        assert RT._WORKERS[(-1, "skeleton")] is not parent
    finally:
        RT._WORKERS.pop((-1, "skeleton")).shutdown()


def test_arm_coverage_of_a_straight_forearm_is_its_one_segment(rng):
    """The arm search scores (shoulder, elbow, hand): with the wrist on the elbow -> hand line (forearm and hand
    share a direction) the coverage is that of the four points; negative control: a bent wrist differs."""
    from warpfit.hull.arm_search import _arm_coverage

    centres = rng.uniform(0.0, 60.0, (300, 3))
    radii = rng.uniform(0.5, 4.0, 300)
    d_rest = rng.uniform(0.0, 30.0, 300)
    C = 40
    pts = np.empty((C, 4, 3))
    pts[:, 0] = (30.0, 30.0, 40.0)
    d1 = rng.normal(size=(C // 4, 3))
    pts[:, 1] = pts[:, 0] + 9.0 * np.repeat(d1 / np.linalg.norm(d1, axis=1, keepdims=True), 4, axis=0)  # shared
    d2 = rng.normal(size=(C, 3))
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    pts[:, 2] = pts[:, 1] + 8.0 * d2
    pts[:, 3] = pts[:, 2] + 3.0 * d2
    full = _arm_coverage(pts, centres, radii, d_rest, 1.0)
    np.testing.assert_allclose(_arm_coverage(pts[:, [0, 1, 3]], centres, radii, d_rest, 1.0), full, rtol=1e-9)
    bent = pts.copy()
    bent[:, 3] = bent[:, 2] + 3.0 * np.roll(d2, 1, axis=0)
    assert np.abs(_arm_coverage(bent, centres, radii, d_rest, 1.0) - full).max() > 1e-3
