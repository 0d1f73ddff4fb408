"""Exact Euclidean distance transform (separable, linear time) and the silhouette-cost reduction.

Method (Felzenszwalb & Huttenlocher 2012, "Distance Transforms of Sampled Functions"): a 1D pass along the
last axis gives each element the squared distance to the nearest site on its own line; then, per remaining
axis, a pass computes ``d(q) = min_p f(p) + (q - p)^2`` as the lower envelope of parabolas. Each thread owns
one line; a line is ``base + i * stride`` with ``base`` from :func:`line_base`, so one kernel serves every
axis of a contiguous (batch, *spatial) buffer.

Exactness: squared distances are int32 (at most 3 * 4096^2 < 2^31). The envelope's breakpoints are kept as
rationals ``zn / zd`` and compared by int64 cross-multiplication, so no float rounding ever picks a wrong
parabola. ``EDT_INF`` marks "no site on this line (yet)".
"""

from typing import Any

import warp as wp

wp.set_module_options({"enable_backward": False})

EDT_INF = wp.constant(wp.int32(2147483647))


@wp.struct
class LineSet:
    """Lines along one axis of a contiguous buffer: element ``i`` of line ``t`` is at
    ``(t // inner_count) * outer_stride + (t % inner_count) + i * stride``."""

    length: int
    stride: int
    inner_count: int
    outer_stride: int


@wp.func
def line_base(ls: LineSet, t: int):
    return (t / ls.inner_count) * ls.outer_stride + (t % ls.inner_count)


@wp.func
def is_site(m: Any, zero: Any, inside: int):
    """A site is a set element (``inside == 0``) or an unset one (``inside == 1``)."""
    s = 0
    if m != zero:
        s = 1
    return s != inside


@wp.func
def nearer_site(q: int, prev: int, nxt: int):
    """Squared distance from q to the nearer of two 1D sites (-1: none) and that site; ties go to ``prev``."""
    best = EDT_INF
    src = int(-1)
    if prev >= 0:
        best = (q - prev) * (q - prev)
        src = prev
    if nxt >= 0:
        dn = (nxt - q) * (nxt - q)
        if dn < best:
            best = dn
            src = nxt
    return wp.vec2i(best, src)


@wp.func
def store_envelope_value(
    i: int,
    src: int,
    d: int,
    final: int,
    with_feat: int,
    dist_out: wp.array(dtype=wp.float32),
    sq_out: wp.array(dtype=wp.int32),
    feat_in: wp.array(dtype=wp.int32),
    feat_out: wp.array(dtype=wp.int32),
):
    """Write one parabola-pass result: the distance (last pass) or squared distance, and the nearest site."""
    if final != 0:
        dist_out[i] = wp.sqrt(float(d))
    else:
        sq_out[i] = d
    if with_feat != 0:
        feat_out[i] = feat_in[src]


@wp.kernel
def edt_first_pass(
    mask: wp.array(dtype=Any),
    ls: LineSet,
    inside: int,
    sq_out: wp.array(dtype=wp.int32),
    feat_out: wp.array(dtype=wp.int32),
    with_feat: int,
):
    """1D pass: squared distance (and flat index) of the nearest site on the same line; EDT_INF/-1 if none."""
    t = wp.tid()
    base = line_base(ls, t)
    n = ls.length
    st = ls.stride
    zero = mask.dtype(0)
    # forward sweep: nearest site at or before q
    last = int(-1)
    for q in range(n):
        i = base + q * st
        if is_site(mask[i], zero, inside):
            last = q
        if last >= 0:
            sq_out[i] = (q - last) * (q - last)
            if with_feat != 0:
                feat_out[i] = base + last * st
        else:
            sq_out[i] = EDT_INF
            if with_feat != 0:
                feat_out[i] = -1
    # backward sweep: keep the nearer of the two
    nxt = int(-1)
    for r in range(n):
        q = n - 1 - r
        i = base + q * st
        if is_site(mask[i], zero, inside):
            nxt = q
        if nxt >= 0:
            d = (nxt - q) * (nxt - q)
            if d < sq_out[i]:
                sq_out[i] = d
                if with_feat != 0:
                    feat_out[i] = base + nxt * st


@wp.kernel
def edt_parabola_pass(
    sq_in: wp.array(dtype=wp.int32),
    feat_in: wp.array(dtype=wp.int32),
    ls: LineSet,
    v: wp.array(dtype=wp.int32),
    zn: wp.array(dtype=wp.int32),
    zd: wp.array(dtype=wp.int32),
    with_feat: int,
    final: int,
    sq_out: wp.array(dtype=wp.int32),
    feat_out: wp.array(dtype=wp.int32),
    dist_out: wp.array(dtype=wp.float32),
):
    """Lower envelope of parabolas ``sq_in[p] + (q - p)^2`` along one line (FH); ``v, zn, zd`` are per-line
    scratch at the line's own element positions (stack slot ``k`` at ``base + k * stride``, coalesced across
    threads when the line stride is not 1). ``final`` writes ``dist_out = sqrt`` (float32, inf if no site)
    instead of ``sq_out``."""
    t = wp.tid()
    base = line_base(ls, t)
    n = ls.length
    st = ls.stride

    # build the envelope: v[k] site positions, z[k] = zn[k] / zd[k] left breakpoint of parabola k (zd > 0)
    k = int(-1)
    for q in range(n):
        fq = sq_in[base + q * st]
        if fq == EDT_INF:
            continue
        if k < 0:
            k = 0
            v[base] = q
            continue
        num = int(0)
        den = int(0)
        while True:
            p = v[base + k * st]
            fp = sq_in[base + p * st]
            num = (fq - fp) + (q - p) * (q + p)
            den = 2 * (q - p)
            pop = False
            if k > 0:
                # intersection s = num / den <= z[k]: parabola k is hidden, pop it
                slot = base + k * st
                if wp.int64(num) * wp.int64(zd[slot]) <= wp.int64(zn[slot]) * wp.int64(den):
                    pop = True
            if pop:
                k -= 1
            else:
                break
        k += 1
        slot = base + k * st
        v[slot] = q
        zn[slot] = num
        zd[slot] = den

    if k < 0:
        # no site on this line
        for q in range(n):
            i = base + q * st
            if final != 0:
                dist_out[i] = wp.inf
            else:
                sq_out[i] = EDT_INF
            if with_feat != 0:
                feat_out[i] = -1
        return

    top = int(k)
    k = int(0)
    for q in range(n):
        # advance while the next parabola's breakpoint z[k+1] < q
        while k < top:
            slot = base + (k + 1) * st
            if wp.int64(zn[slot]) < wp.int64(q) * wp.int64(zd[slot]):
                k += 1
            else:
                break
        p = v[base + k * st]
        src = base + p * st
        d = (q - p) * (q - p) + sq_in[src]
        store_envelope_value(base + q * st, src, d, final, with_feat, dist_out, sq_out, feat_in, feat_out)


@wp.kernel
def edt_feature_coords(
    feat: wp.array(dtype=wp.int32),
    item_size: int,
    ndim: int,
    dims: wp.vec3i,
    coords: wp.array2d(dtype=wp.int32),
):
    """Flat buffer index of the nearest site -> its coordinates inside its own image/volume (-1 if none).
    ``dims`` holds the spatial shape right-aligned: (0, H, W) for 2D, (D, H, W) for 3D."""
    i = wp.tid()
    f = feat[i]
    if f < 0:
        for a in range(ndim):
            coords[i, a] = -1
        return
    r = f % item_size
    for a in range(ndim):
        ax = 2 - a  # innermost axis first
        c = ndim - 1 - a
        coords[i, c] = r % dims[ax]
        r = r / dims[ax]


@wp.kernel
def silhouette_row_sums(
    model: wp.array(dtype=Any),
    observed: wp.array(dtype=Any),
    dist_model: wp.array(dtype=wp.float32),
    dist_observed: wp.array(dtype=wp.float32),
    width: int,
    sums: wp.array2d(dtype=wp.float64),
):
    """Per image row: sum S_m * D(S), sum S * D(S_m), |S_m|, |S| (float64; one thread per row, no atomics).
    A set pixel whose target is empty adds +inf: the caller's documented convention."""
    r = wp.tid()
    base = r * width
    zm = model.dtype(0)
    zo = observed.dtype(0)
    a = wp.float64(0.0)
    b = wp.float64(0.0)
    nm = wp.float64(0.0)
    no = wp.float64(0.0)
    for x in range(width):
        i = base + x
        if model[i] != zm:
            a += wp.float64(dist_observed[i])
            nm += wp.float64(1.0)
        if observed[i] != zo:
            b += wp.float64(dist_model[i])
            no += wp.float64(1.0)
    sums[r, 0] = a
    sums[r, 1] = b
    sums[r, 2] = nm
    sums[r, 3] = no


# ---------------------------------------------------------------------------------------------------------
# Banded variants (the CUDA default): a thread per line leaves a GPU nearly idle (8 x 1004 lines for 8 masks)
# and latency-bound, so each line is cut into bands of ``band`` elements, one thread per (band, line).


@wp.kernel
def edt_chunk_sites(
    mask: wp.array(dtype=Any),
    ls: LineSet,
    inside: int,
    chunk: int,
    nchunks: int,
    first: wp.array(dtype=wp.int32),
    last: wp.array(dtype=wp.int32),
):
    """Per (line, chunk): positions of the first and last site inside the chunk (-1 if none)."""
    t = wp.tid()
    line = t / nchunks
    c = t % nchunks
    base = line_base(ls, line)
    zero = mask.dtype(0)
    q0 = c * chunk
    q1 = wp.min(q0 + chunk, ls.length)
    f = int(-1)
    l = int(-1)
    for q in range(q0, q1):
        if is_site(mask[base + q * ls.stride], zero, inside):
            if f < 0:
                f = q
            l = q
    first[t] = f
    last[t] = l


@wp.kernel
def edt_chunk_fill(
    mask: wp.array(dtype=Any),
    ls: LineSet,
    inside: int,
    chunk: int,
    nchunks: int,
    first: wp.array(dtype=wp.int32),
    last: wp.array(dtype=wp.int32),
    sq_out: wp.array(dtype=wp.int32),
    feat_out: wp.array(dtype=wp.int32),
    with_feat: int,
):
    """1D pass, banded: the nearest site left/right of the chunk comes from the chunk summaries."""
    t = wp.tid()
    line = t / nchunks
    c = t % nchunks
    base = line_base(ls, line)
    st = ls.stride
    zero = mask.dtype(0)
    q0 = c * chunk
    q1 = wp.min(q0 + chunk, ls.length)
    row0 = line * nchunks
    left = int(-1)
    cc = c - 1
    while cc >= 0:
        l = last[row0 + cc]
        if l >= 0:
            left = l
            break
        cc -= 1
    right = int(-1)
    cc = c + 1
    while cc < nchunks:
        f = first[row0 + cc]
        if f >= 0:
            right = f
            break
        cc += 1
    # backward: the next site at or after q, parked in sq_out as a position
    nxt = right
    for r in range(q1 - q0):
        q = q1 - 1 - r
        i = base + q * st
        if is_site(mask[i], zero, inside):
            nxt = q
        sq_out[i] = nxt
    prv = left
    for q in range(q0, q1):
        i = base + q * st
        if is_site(mask[i], zero, inside):
            prv = q
        near = nearer_site(q, prv, sq_out[i])
        best = near[0]
        src = near[1]
        sq_out[i] = best
        if with_feat != 0:
            if src >= 0:
                feat_out[i] = base + src * st
            else:
                feat_out[i] = -1


@wp.kernel
def edt_band_argmin(
    sq_in: wp.array(dtype=wp.int32),
    ls: LineSet,
    nlines: int,
    band: int,
    nbands: int,
    karg: wp.array(dtype=wp.int32),
):
    """Leftmost argmin_p sq_in[p] + (a - p)^2 at each band start a = b * band (b < nbands) and at a = n - 1
    (b = nbands); -1 when the line has no site. Searches outward from a and stops once (a - p)^2 exceeds the
    best value, so the cost is about the distance found. Adjacent threads are adjacent lines (coalesced)."""
    t = wp.tid()
    line = t % nlines
    b = t / nlines
    base = line_base(ls, line)
    n = ls.length
    st = ls.stride
    a = wp.min(b * band, n - 1)
    best = EDT_INF
    arg = int(-1)
    d = int(0)
    while True:
        d2 = d * d
        if arg >= 0 and d2 > best:
            break
        if a - d < 0 and a + d >= n:
            break
        p = a - d
        if p >= 0:
            f = sq_in[base + p * st]
            if f != EDT_INF:
                val = f + d2
                if arg < 0 or val <= best:  # p < any arg found so far: ties go left
                    best = val
                    arg = p
        p = a + d
        if d > 0 and p < n:
            f = sq_in[base + p * st]
            if f != EDT_INF:
                val = f + d2
                if arg < 0 or val < best:
                    best = val
                    arg = p
        d += 1
    karg[b * nlines + line] = arg


@wp.kernel
def edt_band_fill(
    sq_in: wp.array(dtype=wp.int32),
    feat_in: wp.array(dtype=wp.int32),
    ls: LineSet,
    nlines: int,
    band: int,
    nbands: int,
    karg: wp.array(dtype=wp.int32),
    prev: wp.array(dtype=wp.int32),
    zn: wp.array(dtype=wp.int32),
    zd: wp.array(dtype=wp.int32),
    with_feat: int,
    final: int,
    sq_out: wp.array(dtype=wp.int32),
    feat_out: wp.array(dtype=wp.int32),
    dist_out: wp.array(dtype=wp.float32),
):
    """Parabola pass, banded. The leftmost argmin is monotone in the query position, so every output of band
    [a, e) has a nearest site in [k(a), k(e)] (k from edt_band_argmin): FH over just those sites. The stack is a
    linked list stored at each site's own slot (prev, zn/zd = left breakpoint); the ranges (k(a), k(e)] of the
    bands are disjoint, so no two threads write one slot. Outputs are filled right to left, walking prev."""
    t = wp.tid()
    line = t % nlines
    b = t / nlines
    base = line_base(ls, line)
    n = ls.length
    st = ls.stride
    a = b * band
    e = wp.min(a + band, n)
    lo = karg[b * nlines + line]
    if lo < 0:
        for j in range(a, e):
            i = base + j * st
            if final != 0:
                dist_out[i] = wp.inf
            else:
                sq_out[i] = EDT_INF
            if with_feat != 0:
                feat_out[i] = -1
        return
    hi = karg[(b + 1) * nlines + line]
    bottom = lo
    top = int(lo)
    for q in range(lo + 1, hi + 1):
        fq = sq_in[base + q * st]
        if fq == EDT_INF:
            continue
        num = int(0)
        den = int(0)
        while True:
            p = top
            sp = base + p * st
            num = (fq - sq_in[sp]) + (q - p) * (q + p)
            den = 2 * (q - p)
            pop = False
            if p != bottom:
                if wp.int64(num) * wp.int64(zd[sp]) <= wp.int64(zn[sp]) * wp.int64(den):
                    pop = True
            if pop:
                top = prev[sp]
            else:
                break
        sq_ = base + q * st
        prev[sq_] = top
        zn[sq_] = num
        zd[sq_] = den
        top = q
    for r in range(e - a):
        j = e - 1 - r
        while top != bottom:
            s = base + top * st
            if wp.int64(zn[s]) > wp.int64(j) * wp.int64(zd[s]):
                top = prev[s]
            else:
                break
        src = base + top * st
        d = (j - top) * (j - top) + sq_in[src]
        store_envelope_value(base + j * st, src, d, final, with_feat, dist_out, sq_out, feat_in, feat_out)


@wp.kernel
def edt_first_pass_sweep(
    mask: wp.array(dtype=Any),
    ls: LineSet,
    inside: int,
    below: wp.array(dtype=wp.int32),
    sq_out: wp.array(dtype=wp.int32),
    feat_out: wp.array(dtype=wp.int32),
    with_feat: int,
):
    """1D pass along a strided axis for a CPU: one thread per outer block sweeps whole hyper-rows (all
    ``stride`` lines at once, contiguous in memory) down and up, instead of walking each line with stride.
    ``below`` is scratch: the nearest site position at or after q, carried from the hyper-row below."""
    o = wp.tid()
    n = ls.length
    st = ls.stride
    base = o * ls.outer_stride
    zero = mask.dtype(0)
    # downward: nearest site at or before q, kept in sq_out as a position (-1: none yet)
    for q in range(n):
        row = base + q * st
        for x in range(st):
            i = row + x
            if is_site(mask[i], zero, inside):
                sq_out[i] = q
            elif q > 0:
                sq_out[i] = sq_out[i - st]
            else:
                sq_out[i] = -1
    # upward: nearest at or after q, then the nearer of the two
    for r in range(n):
        q = n - 1 - r
        row = base + q * st
        for x in range(st):
            i = row + x
            nx = int(-1)
            if is_site(mask[i], zero, inside):
                nx = q
            elif q < n - 1:
                nx = below[i + st]
            below[i] = nx
            near = nearer_site(q, sq_out[i], nx)
            best = near[0]
            src = near[1]
            sq_out[i] = best
            if with_feat != 0:
                if src >= 0:
                    feat_out[i] = base + src * st + x
                else:
                    feat_out[i] = -1

