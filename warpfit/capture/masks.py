"""Silhouette masks as the fit uses them: clean-up after segmentation, and the image pyramid's downsampling."""

from __future__ import annotations

import cv2
import numpy as np


def foreground_box(mask: np.ndarray):
    """(rows, cols) slices of the bounding box of a (H, W) bool mask's set pixels; None when it has none."""
    rows = np.flatnonzero(mask.any(axis=1))
    if not len(rows):
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)


def clean_masks(masks, *, max_hole: float = 0.005, min_blob: float = 0.05) -> np.ndarray:
    """Segmentation clean-up before carving: holes and specks are what background subtraction adds.

    masks: (K, H, W) 0/1 -> (K, H, W) uint8. Per view: background regions enclosed by the person smaller than
    ``max_hole`` x the person's area are filled (a hole carves a tunnel through the hull; real gaps such as
    between an arm and the torso are far larger); foreground pieces smaller than ``min_blob`` x the largest
    piece are removed (a false-positive blob away from the person). 8-connected foreground.
    """
    m = np.asarray(masks) != 0
    out = np.zeros(m.shape, np.uint8)
    for k in range(m.shape[0]):
        # the person's bounding box holds every piece and every hole: the background outside it is one region
        # with the image border, and a background pixel on the box's edge is 4-adjacent to it
        box = foreground_box(m[k])
        if box is None:
            continue
        fg = np.ascontiguousarray(m[k][box]).view(np.uint8)
        area = int(fg.sum())
        n, lab, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8)
        if n > 2:  # label 0 is the background
            sizes = stats[1:, cv2.CC_STAT_AREA]
            keep = np.zeros(n, np.uint8)
            keep[1:] = sizes >= min_blob * sizes.max()
            fg = keep[lab]
        nb, bg, bstats, _ = cv2.connectedComponentsWithStats(1 - fg, connectivity=4)
        if nb > 1:  # label 0: the person; a hole is a background region not touching the box's edge
            small = bstats[:, cv2.CC_STAT_AREA] <= max_hole * area
            small[0] = False
            small[np.concatenate([bg[0], bg[-1], bg[:, 0], bg[:, -1]])] = False
            fg = fg | small[bg].astype(np.uint8)
        out[k][box] = fg
    return out


def downsample_masks(masks, factor: int) -> np.ndarray:
    """Block-average ``factor`` x ``factor`` pixels, person where the average > 0.5.

    masks: (K, H, W) 0/1 -> (K, ceil(H/f), ceil(W/f)) uint8 (the grid of ``Camera.scaled(factor)``; pixels
    beyond the image count as background)."""
    m = np.asarray(masks) != 0
    if factor == 1:
        return m.astype(np.uint8)
    K, H, W = m.shape
    h, w = -(-H // factor), -(-W // factor)
    if (H, W) != (h * factor, w * factor):
        pad = np.zeros((K, h * factor, w * factor), bool)
        pad[:, :H, :W] = m
        m = pad
    # integer block counts, one axis at a time as ``factor`` strided adds (numpy's sum over a short axis is
    # several times slower), then: average > 0.5 <=> 2 * count > factor^2
    acc = np.uint8 if factor * factor <= 255 else np.uint32
    m = m.view(np.uint8)
    cols = m[:, :, 0::factor].astype(acc)
    for i in range(1, factor):
        cols += m[:, :, i::factor]
    count = cols[:, 0::factor].copy()
    for i in range(1, factor):
        count += cols[:, i::factor]
    return (count > (factor * factor) // 2).astype(np.uint8)


def clean_person(mask, landmarks=None, *, max_hole: float = 0.01, near: float = 0.05, min_piece: float = 0.002,
                 bones=None, min_visibility: float = 0.5) -> np.ndarray:
    """Clean-up of one person's mask made from a colour frame (segmentation or plate subtraction).

    mask: (H, W) 0/1 -> (H, W) uint8 0/1. Kept: the largest 8-connected piece (the person), and pieces of at
    least ``min_piece`` x its area within ``near`` x its height of it (a hand or foot parted from the body by a
    thin wrist or ankle), or holding a visible landmark. Holes smaller than ``max_hole`` x the person's area are
    filled (real gaps, between the legs or an arm and the torso, are larger). landmarks: optional (N, 3)
    [x px, y px, visibility] and ``bones`` (parent, tip) index pairs (the hands and feet,
    :data:`warpfit.capture.segmentation.EXTREMITY_BONES`): a visible tip outside the mask whose parent is inside
    is joined to it by a stroke as wide as the limb there (a hand or foot the segmentation cut off).
    """
    m = (np.asarray(mask) != 0).astype(np.uint8)
    h, w = m.shape
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return m
    areas = stats[1:, cv2.CC_STAT_AREA]
    best = 1 + int(np.argmax(areas))
    body = (lab == best).astype(np.uint8)
    height = int(stats[best, cv2.CC_STAT_HEIGHT])
    reach = max(1, int(round(near * height)))
    around = cv2.dilate(body, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * reach + 1, 2 * reach + 1)))
    keep = np.zeros(n, bool)
    keep[np.unique(lab[around != 0])] = True
    keep[1:] &= areas >= min_piece * areas[best - 1]
    keep[0], keep[best] = False, True
    vis = None
    if landmarks is not None:
        lm = np.asarray(landmarks, np.float64).reshape(-1, 3)
        vis = lm[:, 2] >= min_visibility
        inside = (lm[:, 0] >= 0) & (lm[:, 0] < w) & (lm[:, 1] >= 0) & (lm[:, 1] < h) & vis
        for x, y in lm[inside, :2]:
            i = lab[int(y), int(x)]
            if i:
                keep[i] = True
    out = keep[lab].astype(np.uint8)
    if landmarks is not None and bones:
        dist = cv2.distanceTransform(out, cv2.DIST_L2, 3)
        for a, b in bones:
            pa, pb = lm[a], lm[b]
            if not (vis[a] and vis[b]):
                continue
            ia = (int(round(pa[1])), int(round(pa[0])))
            ib = (int(round(pb[1])), int(round(pb[0])))
            if not (0 <= ia[0] < h and 0 <= ia[1] < w and 0 <= ib[0] < h and 0 <= ib[1] < w):
                continue
            if out[ia] and not out[ib]:
                r = max(1, int(round(0.7 * dist[ia])))  # the limb's half-width at the parent, a little less
                cv2.line(out, (ia[1], ia[0]), (ib[1], ib[0]), 1, thickness=2 * r)
    area = int(out.sum())
    nb, bg, bstats, _ = cv2.connectedComponentsWithStats(1 - out, connectivity=4)
    if nb > 1:
        small = bstats[:, cv2.CC_STAT_AREA] <= max_hole * area
        small[0] = False  # label 0: the person
        small[np.concatenate([bg[0], bg[-1], bg[:, 0], bg[:, -1]])] = False  # the outside touches the border
        out = out | small[bg].astype(np.uint8)
    return out
