"""Contour matching must not depend on the order of edges inside an outline cell.

That order comes from atomics (``fill_outline_cells``), so on a GPU it changes from run to run; with a
first-found tie rule the matches, and with them the objective, changed run to run on CUDA (measured on an H200:
relative spread 3e-5 of E at 8 x 1004, 8e-3 at 2 x 64, and the CUDA-graph check failing). Ties go to the
smaller edge id now. On the CPU the order is fixed, so these tests permute it by hand.
"""

import numpy as np

from warpfit.ops import contour as ops


def _wp():
    import warpfit.runtime as rt

    return rt.warp()


def _reverse_cells(grid):
    """Reverse the edge order inside every cell of a filled OutlineGrid (what another atomic order gives)."""
    binned = grid.binned.numpy()
    start, fill = grid.flat_start.numpy(), grid.flat_fill.numpy()
    for s, n in zip(start, fill):
        if n > 1:
            binned[s:s + n] = binned[s:s + n][::-1].copy()
    grid.binned.assign(binned)


def test_tie_goes_to_the_smaller_edge_whatever_the_cell_order(device):
    wp = _wp()
    # two outline edges sharing vertex 0; the point (5, 5) is nearest to that vertex: an exact tie (d^2 = 50)
    uv = wp.array(np.array([[10, 10], [20, 10], [10, 20]], np.float32), dtype=wp.vec2, device=device)
    edges = wp.array(np.array([[0, 1], [0, 2]], np.int32), dtype=wp.int32, device=device)
    outline = wp.array(np.array([[1, 0]], np.int32), dtype=wp.int32, device=device)  # compacted: edge 1 first
    counts = wp.array(np.array([2], np.int32), dtype=wp.int32, device=device)
    points = wp.array(np.array([[[5.0, 5.0]]], np.float32), dtype=wp.vec2, device=device)
    point_counts = wp.array(np.array([1], np.int32), dtype=wp.int32, device=device)
    grid = ops.OutlineGrid(1, 32, 32, 2, cell=64.0, device=device)  # one cell holds both edges
    ops.bin_outline_edges(edges, outline, counts, uv, grid)
    first = ops.match_contour_points(points, point_counts, edges, uv, grid).numpy().copy()
    _reverse_cells(grid)
    assert grid.binned.numpy()[:2].tolist() in ([0, 1], [1, 0])
    second = ops.match_contour_points(points, point_counts, edges, uv, grid).numpy()
    assert first[0, 0] == 0 and second[0, 0] == 0


def test_scene_matches_do_not_depend_on_cell_order(device):
    from test_objective import _scene

    wp = _wp()
    V, F, cams, obs, obj = _scene(device, n_cams=3)
    v = wp.array(V.astype(np.float32), dtype=wp.vec3, device=device)
    obj.select(v)
    before = obj.match.numpy().copy()
    assert (before >= 0).sum() > 100
    _reverse_cells(obj.grid)
    ops.match_contour_points(obj.points, obj.point_counts, obj.edges, obj._sel_uv, obj.grid, match=obj.match)
    np.testing.assert_array_equal(obj.match.numpy(), before)
