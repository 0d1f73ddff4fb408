"""Exact Euclidean distance transform (separable, linear time) and the silhouette-cost reduction.

Method (Felzenszwalb & Huttenlocher 2012, "Distance Transforms of Sampled Functions"): a 1D pass along one
axis gives each element the squared distance to the nearest site on its own line; then, per remaining axis, a
pass computes ``d(q) = min_p f(p) + (q - p)^2`` as the lower envelope of parabolas. A line is
``base + i * stride`` with ``base`` from :func:`line_base`, so one kernel serves every axis of a contiguous
(batch, *spatial) buffer.

Exactness: squared distances are int32 (at most 3 * 4096^2 < 2^31). The envelope's breakpoints are kept as
rationals ``zn / zd`` and compared by int64 cross-multiplication, so no float rounding ever picks a wrong
parabola. ``EDT_INF`` marks "no site on this line (yet)".

Two launch sequences (``warpfit.ops.distance``): ``lines`` (one thread per line: :func:`edt_first_pass` /
:func:`edt_first_pass_sweep`, :func:`edt_parabola_pass`) and ``pba`` for GPUs: the 1D pass in one kernel with
shared-memory segment summaries (:func:`edt_column_words`), the last pass by parallel banding in shared memory
(:func:`edt_line_pba`; Cao et al. 2010), and banded kernels (a thread per band of a line) for the middle pass
in 3D and for lines longer than ``TILE_LINE``. Warp issues a block barrier after every shared-tile write, so
per-thread writes sit in block-uniform loops.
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


@wp.kernel
def signed_boundary_distance(
    outside: wp.array(dtype=wp.float32),
    inside: wp.array(dtype=wp.float32),
    mask: wp.array(dtype=wp.uint8),
    kind: wp.array(dtype=wp.int32),
    height: int,
    width: int,
    out: wp.array(dtype=wp.float32),
):
    """Signed distance to a silhouette's boundary (+ outside, - inside, the boundary half a pixel from the pixel
    centres beside it) from the two exact transforms, one thread per pixel of K images: ``outside - 0.5`` off the
    mask, ``0.5 - inside`` on it; kind[k] 1 (empty image): height + width; 2 (full image): -(distance to the
    image border + 0.5)."""
    i = wp.tid()
    n = height * width
    k = i / n
    if kind[k] == 1:
        out[i] = wp.float32(height + width)
        return
    if kind[k] == 2:
        r = i - k * n
        y = r / width
        x = r - y * width
        border = wp.min(wp.min(y + 1, height - y), wp.min(x + 1, width - x))
        out[i] = -(wp.float32(border) - 0.5)
        return
    if mask[i] != wp.uint8(0):
        out[i] = 0.5 - inside[i]
    else:
        out[i] = outside[i] - 0.5


# ---------------------------------------------------------------------------------------------------------
# Banded kernels (pba's middle pass in 3D and its lines longer than TILE_LINE): one thread per line leaves a GPU
# nearly idle and latency-bound, so each line is cut into bands of ``band`` elements, one thread per (band, line).


@wp.func
def line_sites(mask: Any, base: int, st: int, q0: int, q1: int, zero: Any, inside: int):
    """First and last site among elements [q0, q1) of the line at ``base`` (stride ``st``), -1 if none, and their
    bit mask (bit q - q0; only meaningful for q1 - q0 <= 32)."""
    f = int(-1)
    l = int(-1)
    bm = wp.uint32(0)
    last_q = q1 - 1
    # 4 loads in flight per step (clamped to the range, the extras masked off): the loop is latency-bound
    for g in range(0, q1 - q0, 4):
        q = q0 + g
        s0 = is_site(mask[base + q * st], zero, inside)
        s1 = is_site(mask[base + wp.min(q + 1, last_q) * st], zero, inside) and q + 1 <= last_q
        s2 = is_site(mask[base + wp.min(q + 2, last_q) * st], zero, inside) and q + 2 <= last_q
        s3 = is_site(mask[base + wp.min(q + 3, last_q) * st], zero, inside) and q + 3 <= last_q
        for k in range(4):
            hit = s0
            if k == 1:
                hit = s1
            elif k == 2:
                hit = s2
            elif k == 3:
                hit = s3
            if hit:
                if f < 0:
                    f = q + k
                l = q + k
                bm = bm | (wp.uint32(1) << wp.uint32(g + k))
    return f, l, bm


@wp.kernel
def edt_chunk_sites(
    mask: wp.array(dtype=Any),
    ls: LineSet,
    inside: int,
    chunk: int,
    nlines: int,
    first: wp.array(dtype=wp.int32),
    last: wp.array(dtype=wp.int32),
    bits: wp.array(dtype=wp.uint32),
):
    """Per (line, chunk of ``chunk <= 32`` elements), chunk-major (thread ``c * nlines + line``: adjacent threads
    on adjacent lines, coalesced along a strided axis): the first and last site inside the chunk (-1 if none)
    and the chunk's sites as a bit mask (bit q - q0)."""
    t = wp.tid()
    line = t % nlines
    c = t / nlines
    base = line_base(ls, line)
    zero = mask.dtype(0)
    q0 = c * chunk
    q1 = wp.min(q0 + chunk, ls.length)
    f, l, bm = line_sites(mask, base, ls.stride, q0, q1, zero, inside)
    first[t] = f
    last[t] = l
    bits[t] = bm


@wp.func
def store_line_dist(a: wp.array(dtype=wp.int32), i: int, q: int, best: int, src: int):
    """1D-pass result as a squared distance (EDT_INF if no site)."""
    a[i] = best


@wp.func
def store_line_dist(a: wp.array(dtype=wp.int16), i: int, q: int, best: int, src: int):
    """1D-pass result as the distance itself, int16 (sides <= 4096), -1 if no site: half the int32 traffic."""
    if src >= 0:
        a[i] = wp.int16(wp.abs(q - src))
    else:
        a[i] = wp.int16(-1)


@wp.kernel
def edt_chunk_fill_bits(
    ls: LineSet,
    chunk: int,
    nchunks: int,
    nlines: int,
    first: wp.array(dtype=wp.int32),
    last: wp.array(dtype=wp.int32),
    bits: wp.array(dtype=wp.uint32),
    sq_out: wp.array(dtype=Any),
    feat_out: wp.array(dtype=wp.int32),
    with_feat: int,
):
    """1D pass from the chunk summaries alone (chunk-major threads, as :func:`edt_chunk_sites`): the
    sites come from the chunk's bit mask, so the mask is not read again and each output is stored once, with
    no read-back (a gap between two sites is filled when its right site is reached)."""
    t = wp.tid()
    line = t % nlines
    c = t / nlines
    base = line_base(ls, line)
    st = ls.stride
    q0 = c * chunk
    q1 = wp.min(q0 + chunk, ls.length)
    left = int(-1)
    cc = c - 1
    while cc >= 0:
        l = last[cc * nlines + line]
        if l >= 0:
            left = l
            break
        cc -= 1
    right = int(-1)
    cc = c + 1
    while cc < nchunks:
        f = first[cc * nlines + line]
        if f >= 0:
            right = f
            break
        cc += 1
    bm = bits[t]
    prv = left
    gap = q0
    for q in range(q0, q1 + 1):
        site = False
        nxt = right
        if q < q1:
            site = ((bm >> wp.uint32(q - q0)) & wp.uint32(1)) != wp.uint32(0)
            nxt = q
        if site or q == q1:
            for j in range(gap, q):
                near = nearer_site(j, prv, nxt)
                src = near[1]
                store_line_dist(sq_out, base + j * st, j, near[0], src)
                if with_feat != 0:
                    if src >= 0:
                        feat_out[base + j * st] = base + src * st
                    else:
                        feat_out[base + j * st] = -1
            if site:
                store_line_dist(sq_out, base + q * st, q, 0, q)
                if with_feat != 0:
                    feat_out[base + q * st] = base + q * st
                prv = q
                gap = q + 1


# One-kernel 1D pass for lines up to COL_SEGS * COL_WORDS * 32 elements along a strided axis (pba's first pass):
# a block holds COL_LINES adjacent lines (a warp's lanes: adjacent addresses, so every load and store is
# coalesced) times COL_SEGS segments, one thread each. Each thread packs its segment's sites into 32-bit words in
# a shared tile and publishes its first and last site; after one barrier the nearest site beyond the segment on
# either side comes from the neighbours' summaries in shared memory, and every element is written once from the
# words (next site by a bit scan). Cross-segment state never leaves the block.
COL_LINES = wp.constant(32)  # lines per block
COL_SEGS = wp.constant(16)  # segments (threads) per line
COL_WORDS = wp.constant(2)  # 32-element site words per segment: lines <= COL_SEGS * COL_WORDS * 32 = 1024
COL_LANES = wp.constant(512)  # COL_LINES * COL_SEGS (block_dim)
COL_SLOTS = wp.constant(1024)  # COL_LANES * COL_WORDS


@wp.func
def low_bit_index(b: wp.uint32):
    """Index of the lowest set bit of a nonzero word (popcount of the bits below it)."""
    return wp.bit_count((b & (~b + wp.uint32(1))) - wp.uint32(1))


@wp.kernel
def edt_column_words(
    mask: wp.array(dtype=Any),
    ls: LineSet,
    inside: int,
    nlines: int,
    with_feat: int,
    sq_out: wp.array(dtype=Any),
    feat_out: wp.array(dtype=wp.int32),
):
    """1D pass (launch_tiled, block_dim = COL_LANES; block b holds lines [b * COL_LINES, +COL_LINES)) for lines
    of at most COL_SEGS * COL_WORDS * 32 elements: ``sq_out`` (int32 squared distances / int16 distances, see
    :func:`store_line_dist`) and, with ``with_feat``, ``feat_out`` (flat index of the nearest site, -1 if none)."""
    blk, lane = wp.tid()
    bd = wp.block_dim()
    n = ls.length
    st = ls.stride
    seg = (n + COL_SEGS - 1) / COL_SEGS
    zero = mask.dtype(0)
    words = wp.tile_zeros(shape=COL_SLOTS, dtype=wp.uint32, storage="shared")  # word w of lane g at w * LANES + g
    first_t = wp.tile_zeros(shape=COL_LANES, dtype=int, storage="shared")
    last_t = wp.tile_zeros(shape=COL_LANES, dtype=int, storage="shared")
    # (1) site words and the first / last site of each (line, segment); lane g = segment * COL_LINES + line
    j0 = int(0)
    while j0 < COL_LANES:
        g = j0 + lane
        gi = wp.min(g, COL_LANES - 1)
        line = blk * COL_LINES + gi % COL_LINES
        q0 = (gi / COL_LINES) * seg
        q1 = wp.min(q0 + seg, n)
        ok = g < COL_LANES and line < nlines
        base = int(0)
        if ok:
            base = line_base(ls, line)
        f = int(-1)
        l = int(-1)
        for w in range(COL_WORDS):
            a = q0 + 32 * w
            bm = wp.uint32(0)
            if ok:
                wf, wl, wb = line_sites(mask, base, st, a, wp.min(a + 32, q1), zero, inside)
                bm = wb
                if f < 0:
                    f = wf
                if wl >= 0:
                    l = wl
            wp.tile_scatter_masked(words, w * COL_LANES + gi, bm, ok)
        wp.tile_scatter_masked(first_t, gi, f, ok)
        wp.tile_scatter_masked(last_t, gi, l, ok)
        j0 += bd
    # (2) every element once, from the words: the previous site carried forward, the next one by a bit scan
    j0 = int(0)
    while j0 < COL_LANES:
        g = j0 + lane
        gi = wp.min(g, COL_LANES - 1)
        c = gi % COL_LINES
        s = gi / COL_LINES
        line = blk * COL_LINES + c
        q0 = s * seg
        q1 = wp.min(q0 + seg, n)
        if g < COL_LANES and line < nlines:
            base = line_base(ls, line)
            prv = int(-1)  # the last site above the segment
            ss = s - 1
            while ss >= 0 and prv < 0:
                prv = last_t[ss * COL_LINES + c]
                ss -= 1
            below = int(-1)  # the first site below the segment
            ss = s + 1
            while ss < COL_SEGS and below < 0:
                below = first_t[ss * COL_LINES + c]
                ss += 1
            for w in range(COL_WORDS):
                a = q0 + 32 * w
                e = wp.min(a + 32, q1)
                if a < e:
                    bm = words[w * COL_LANES + gi]
                    after = below  # the first site after this word
                    ww = w + 1
                    while ww < COL_WORDS:
                        nb = words[ww * COL_LANES + gi]
                        if nb != wp.uint32(0) and q0 + 32 * ww < q1:
                            after = q0 + 32 * ww + low_bit_index(nb)
                            break
                        ww += 1
                    for q in range(a, e):
                        rest = bm >> wp.uint32(q - a)
                        nxt = after
                        if rest != wp.uint32(0):
                            nxt = q + low_bit_index(rest)
                            if nxt == q:
                                prv = q
                        near = nearer_site(q, prv, nxt)
                        src = near[1]
                        i = base + q * st
                        store_line_dist(sq_out, i, q, near[0], src)
                        if with_feat != 0:
                            if src >= 0:
                                feat_out[i] = base + src * st
                            else:
                                feat_out[i] = -1
        j0 += bd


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


# ---------------------------------------------------------------------------------------------------------
# Shared-memory tiles of the last pass (edt_line_pba): TILE_ROWS consecutive contiguous lines per block.

TILE_LINE = wp.constant(1024)  # longest line a tile holds (a tile shape is compile-time)
TILE_ROWS = wp.constant(2)  # lines per block (PBA_BANDS threads a line)
TILE_ELEMS = wp.constant(TILE_ROWS * TILE_LINE)  # the block's line tile


@wp.func
def line_value(v: wp.int16):
    """Squared 1D distance from an int16 distance (-1: no site on the line -> EDT_INF)."""
    if v < wp.int16(0):
        return EDT_INF
    return int(v) * int(v)


@wp.func
def line_value(v: wp.int32):
    """Squared distance as stored (EDT_INF: none)."""
    return int(v)


@wp.func
def site_value(v: wp.int16):
    """line_value of an element known to be a site (no EDT_INF test)."""
    return int(v) * int(v)


@wp.func
def site_value(v: wp.int32):
    """line_value of an element known to be a site."""
    return int(v)


# ---------------------------------------------------------------------------------------------------------
# Parallel-banding line pass (Cao et al. 2010, phases 2-3): the last parabola pass along the contiguous
# axis with no step whose cost grows with the distance found. Each line of the shared tile is cut into
# PBA_BANDS bands of m <= PBA_DEPTH elements, one thread each: (1) the thread builds its band's lower
# envelope (FH stack) in its own PBA_DEPTH slots of a shared tile; (2) neighbouring groups of bands merge their
# envelopes pairwise in log2(PBA_BANDS) rounds (the bridge of two lower hulls: dominated sites leave the left
# group's end and the right group's start, so each band keeps a contiguous range [lo, hi) of its stack);
# (3) the survivors are compacted per line and each thread colours its band by walking the envelope from the
# entry at its band start, found by binary search. Parabola ``f(p) + (q - p)^2`` <-> point (p, f(p) + p^2):
# the envelope is the lower convex hull of those points.
# Shared-memory banks: the band length m is odd (ceil(n / PBA_BANDS), plus 1 if even), so the threads of a
# line, each at the same offset of its own band, hit distinct banks of the line tile; the stacks are stored
# slot-major (slot k of band g at k * PBA_LANES + g) so that they do too, whatever each stack's depth.

PBA_BANDS = wp.constant(16)  # bands (threads) per line, a power of two (the constants below follow from it)
PBA_DEPTH = wp.constant(TILE_LINE // PBA_BANDS + 1)  # longest band (odd m) on a TILE_LINE line: slots per band
PBA_LANES = wp.constant(TILE_ROWS * PBA_BANDS)  # one thread per band of the block's lines
PBA_SLOTS = wp.constant(PBA_LANES * PBA_DEPTH)  # stack slots; >= TILE_ELEMS (reused for the results)
PBA_NOCUT = wp.constant(1073741824)  # "keep the whole left group" (no slot code is this large)


@wp.func
def hull_hidden(l: int, fl: int, t: int, ft: int, r: int, fr: int):
    """Is site t (l < t < r) off the strict lower envelope of the three parabolas, i.e. is the breakpoint
    of (t, r) at or left of that of (l, t)? ``(fr - ft + r^2 - t^2) / (r - t) <= (ft - fl + t^2 - l^2) / (t - l)``
    by int64 cross-multiplication (the FH pop test; ties pop: t then wins at one point at most)."""
    n1 = (ft - fl) + (t - l) * (t + l)
    n2 = (fr - ft) + (r - t) * (r + t)
    return wp.int64(n2) * wp.int64(t - l) <= wp.int64(n1) * wp.int64(r - t)


@wp.func
def pba_first(lo: Any, hi: Any, g0: int, g1: int):
    """Slot code ``PBA_DEPTH * g + k`` (entry k of band g's stack) of the first surviving entry of bands
    [g0, g1), -1 if none. Codes increase with the site position."""
    g = int(g0)
    while g < g1:
        a = lo[g]
        if hi[g] > a:
            return g * PBA_DEPTH + a
        g += 1
    return int(-1)


@wp.func
def pba_last(lo: Any, hi: Any, g0: int, g1: int):
    """Slot code of the last surviving stack entry of bands [g0, g1), -1 if none."""
    g = g1 - 1
    while g >= g0:
        h = hi[g]
        if h > lo[g]:
            return g * PBA_DEPTH + h - 1
        g -= 1
    return int(-1)


@wp.func
def pba_prev(lo: Any, hi: Any, c: int, g0: int):
    """The surviving entry before slot code c within bands [g0, c's band], -1 if none."""
    g = c / PBA_DEPTH
    if c % PBA_DEPTH - 1 >= lo[g]:
        return c - 1
    return pba_last(lo, hi, g0, g)


@wp.func
def pba_next(lo: Any, hi: Any, c: int, g1: int):
    """The surviving entry after slot code c within bands [c's band, g1), -1 if none."""
    g = c / PBA_DEPTH
    if c % PBA_DEPTH + 1 < hi[g]:
        return c + 1
    return pba_first(lo, hi, g + 1, g1)


@wp.func
def pba_slot(c: int):
    """Shared stack index of slot code c (slot-major: entry k of band g at k * PBA_LANES + g)."""
    return (c % PBA_DEPTH) * PBA_LANES + c / PBA_DEPTH


@wp.kernel
def edt_line_pba(
    sq_in: wp.array(dtype=Any),
    feat_in: wp.array(dtype=wp.int32),
    n: int,
    nlines: int,
    with_feat: int,
    feat_out: wp.array(dtype=wp.int32),
    dist_out: wp.array(dtype=wp.float32),
):
    """Final parabola pass over contiguous lines of ``n <= TILE_LINE`` elements by parallel banding
    (launch_tiled, block_dim = PBA_LANES; a block holds TILE_ROWS consecutive lines). ``sq_in``: int32 squared
    distances or int16 distances of the previous pass (:func:`line_value`). All state is in shared tiles, and
    every loop that holds a cooperative call is block-uniform; virtual lanes ``g = j0 + lane`` step by
    ``block_dim`` so a CPU block of one lane does all PBA_LANES bands. Writes ``dist_out`` (float32 pixels, inf if the
    line has no site) and, with ``with_feat``, ``feat_out = feat_in[nearest site]`` (-1 if none)."""
    blk, lane = wp.tid()
    line0 = blk * TILE_ROWS
    bd = wp.block_dim()
    f = wp.tile_load(sq_in, shape=TILE_ELEMS, offset=line0 * n, storage="shared")
    # band stacks, then the results; neither zero-filled: every element is written before it is read
    stk = wp.tile_empty(shape=PBA_SLOTS, dtype=wp.int16, storage="shared")
    lo = wp.tile_zeros(shape=PBA_LANES, dtype=int, storage="shared")  # surviving range [lo, hi) of each stack
    hi = wp.tile_zeros(shape=PBA_LANES, dtype=int, storage="shared")
    cut_t = wp.tile_zeros(shape=PBA_LANES, dtype=int, storage="shared")  # per merged group: last kept left code
    cut_h = wp.tile_zeros(shape=PBA_LANES, dtype=int, storage="shared")  # and first kept right code
    m = (n + PBA_BANDS - 1) / PBA_BANDS
    if m % 2 == 0:
        m += 1  # odd: conflict-free bank access (bands past the line end stay empty)

    # (1) each band's lower envelope: FH, the stack in the band's own slots (a push per block-uniform step)
    j0 = int(0)
    while j0 < PBA_LANES:
        g = j0 + lane
        r = g / PBA_BANDS
        ok = g < PBA_LANES and line0 + r < nlines
        t0 = r * n
        a = (g % PBA_BANDS) * m
        top = int(-1)
        xt = int(0)  # the top two entries' sites and values, kept in registers: the first pop test of a
        ft = int(0)  # step reads no shared memory, and a pop reads one entry
        xl = int(0)
        fl = int(0)
        for s in range(m):
            q = a + s
            push = False
            if ok and q < n:
                fq = line_value(f[t0 + q])
                if fq != EDT_INF:
                    push = True
                    while top > 0 and hull_hidden(xl, fl, xt, ft, q, fq):
                        top -= 1
                        xt = xl
                        ft = fl
                        if top > 0:
                            xl = int(stk[(top - 1) * PBA_LANES + g])
                            fl = site_value(f[t0 + xl])
                    top += 1
                    xl = xt
                    fl = ft
                    xt = q
                    ft = fq
            wp.tile_scatter_masked(stk, wp.max(top, 0) * PBA_LANES + wp.min(g, PBA_LANES - 1), wp.int16(q), push)
        wp.tile_scatter_masked(hi, wp.min(g, PBA_LANES - 1), top + 1, ok)
        j0 += bd

    # (2) merge groups of ``half`` bands pairwise: the bridge of the left and right lower hulls
    half = int(1)
    while half < PBA_BANDS:
        gs = 2 * half
        j0 = int(0)
        while j0 < PBA_LANES:
            g = j0 + lane
            merger = g < PBA_LANES and (g % PBA_BANDS) % gs == 0
            tc = PBA_NOCUT
            hc = int(-1)
            if merger:
                t0 = (g / PBA_BANDS) * n
                gm = g + half
                ge = g + gs
                tl = pba_last(lo, hi, g, gm)
                hr = pba_first(lo, hi, gm, ge)
                if tl >= 0 and hr >= 0:
                    pl = pba_prev(lo, hi, tl, g)
                    nr = pba_next(lo, hi, hr, ge)
                    xt = int(stk[pba_slot(tl)])
                    ft = site_value(f[t0 + xt])
                    xh = int(stk[pba_slot(hr)])
                    fh = site_value(f[t0 + xh])
                    # the neighbours pl / nr of the two ends, their sites and values cached while they stay
                    xp = int(0)
                    fp = int(0)
                    if pl >= 0:
                        xp = int(stk[pba_slot(pl)])
                        fp = site_value(f[t0 + xp])
                    xn = int(0)
                    fn = int(0)
                    if nr >= 0:
                        xn = int(stk[pba_slot(nr)])
                        fn = site_value(f[t0 + xn])
                    while True:
                        if pl >= 0 and hull_hidden(xp, fp, xt, ft, xh, fh):  # the left end is dominated: drop it
                            tl = pl
                            xt = xp
                            ft = fp
                            pl = pba_prev(lo, hi, tl, g)
                            if pl >= 0:
                                xp = int(stk[pba_slot(pl)])
                                fp = site_value(f[t0 + xp])
                            continue
                        if nr >= 0 and hull_hidden(xt, ft, xh, fh, xn, fn):  # the right start is dominated
                            hr = nr
                            xh = xn
                            fh = fn
                            nr = pba_next(lo, hi, hr, ge)
                            if nr >= 0:
                                xn = int(stk[pba_slot(nr)])
                                fn = site_value(f[t0 + xn])
                            continue
                        break
                    tc = tl
                    hc = hr
            gi = wp.min(g, PBA_LANES - 1)
            wp.tile_scatter_masked(cut_t, gi, tc, merger)
            wp.tile_scatter_masked(cut_h, gi, hc, merger)
            j0 += bd
        # every band trims its own range by its group's cut (slot codes increase with the site position)
        j0 = int(0)
        while j0 < PBA_LANES:
            g = j0 + lane
            ok = g < PBA_LANES
            gi = wp.min(g, PBA_LANES - 1)
            w = (g % PBA_BANDS) % gs
            a = lo[gi]
            e = hi[gi]
            if ok:
                if w < half:
                    e = wp.max(wp.min(e, cut_t[g - w] - g * PBA_DEPTH + 1), a)
                else:
                    a = wp.min(wp.max(a, cut_h[g - w] - g * PBA_DEPTH), e)
            wp.tile_scatter_masked(lo, gi, a, ok)
            wp.tile_scatter_masked(hi, gi, e, ok)
            j0 += bd
        half = gs

    # (3) compact each line's envelope: line r's sites at env[r * TILE_LINE + k], k < its total
    env = wp.tile_empty(shape=TILE_ELEMS, dtype=wp.int16, storage="shared")
    pre_t = wp.tile_zeros(shape=PBA_LANES, dtype=int, storage="shared")  # survivors in the bands before g
    j0 = int(0)
    while j0 < PBA_LANES:
        g = j0 + lane
        ok = g < PBA_LANES
        gi = wp.min(g, PBA_LANES - 1)
        r = gi / PBA_BANDS
        a = lo[gi]
        e = hi[gi]
        pre = int(0)
        for c in range(r * PBA_BANDS, gi):
            pre += hi[c] - lo[c]
        wp.tile_scatter_masked(pre_t, gi, pre, ok)
        for s in range(m):
            src = wp.min(a + s, PBA_DEPTH - 1) * PBA_LANES + gi
            wp.tile_scatter_masked(env, wp.min(r * TILE_LINE + pre + s, TILE_ELEMS - 1), stk[src], ok and a + s < e)
        j0 += bd

    # (4) colour each band from the envelope entry at its start (binary search). The nearest site of each
    # element goes to the free stack tile, so the distances and features leave the block as coalesced stores.
    j0 = int(0)
    while j0 < PBA_LANES:
        g = j0 + lane
        gi = wp.min(g, PBA_LANES - 1)
        r = gi / PBA_BANDS
        ok = g < PBA_LANES and line0 + r < nlines
        t0 = r * n
        e0 = r * TILE_LINE
        a = (gi % PBA_BANDS) * m
        gz = r * PBA_BANDS + PBA_BANDS - 1  # the line's last band
        tot = pre_t[gz] + hi[gz] - lo[gz]
        # entry k+1 beats entry k at query j  <=>  (f1 - f0) + (x1 - x0)(x1 + x0) < 2 j (x1 - x0); true for
        # k below the entry that holds j, false from it on (breakpoints strictly increase)
        k = int(0)
        if ok and tot > 1 and a < n:
            kl = int(0)
            kh = tot - 1
            while kl < kh:
                mid = (kl + kh) / 2
                x0 = int(env[e0 + mid])
                x1 = int(env[e0 + mid + 1])
                if (site_value(f[t0 + x1]) - site_value(f[t0 + x0])) + (x1 - x0) * (x1 + x0) < 2 * a * (x1 - x0):
                    kl = mid + 1
                else:
                    kh = mid
            k = kl
        x0 = int(-1)
        f0 = int(0)
        x1 = int(0)  # the next entry, and its test "entry k + 1 beats entry k at j" as num < j * den, in
        f1 = int(0)  # registers: a step that does not advance reads no shared memory
        num = int(1)
        den = int(0)  # k is the last entry: never advance
        if ok and tot > 0:
            x0 = int(env[e0 + k])
            f0 = site_value(f[t0 + x0])
            if k < tot - 1:
                x1 = int(env[e0 + k + 1])
                f1 = site_value(f[t0 + x1])
                num = (f1 - f0) + (x1 - x0) * (x1 + x0)
                den = 2 * (x1 - x0)
        for s in range(m):
            j = a + s
            has = ok and j < n
            if has:
                while num < j * den:
                    k += 1
                    x0 = x1
                    f0 = f1
                    num = 1
                    den = 0
                    if k < tot - 1:
                        x1 = int(env[e0 + k + 1])
                        f1 = site_value(f[t0 + x1])
                        num = (f1 - f0) + (x1 - x0) * (x1 + x0)
                        den = 2 * (x1 - x0)
            # the nearest site as a tile index (-1: none), so the store below needs no line number
            near = int(-1)
            if x0 >= 0:
                near = t0 + x0
            wp.tile_scatter_masked(stk, wp.min(t0 + j, TILE_ELEMS - 1), wp.int16(near), has)
        j0 += bd
    # coalesced stores of the block's lines as one flat range (tile index i = r * n + j)
    base = line0 * n
    count = wp.min(TILE_ROWS, nlines - line0) * n
    if with_feat != 0:
        for i in range(lane, count, bd):
            p = int(stk[i])
            val = float(wp.inf)
            fi = int(-1)
            if p >= 0:
                val = wp.sqrt(float((i - p) * (i - p) + site_value(f[p])))
                fi = feat_in[base + p]
            dist_out[base + i] = val
            feat_out[base + i] = fi
    else:
        for i in range(lane, count, bd):
            p = int(stk[i])
            val = float(wp.inf)
            if p >= 0:
                val = wp.sqrt(float((i - p) * (i - p) + site_value(f[p])))
            dist_out[base + i] = val
