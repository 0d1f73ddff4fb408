"""NumPy/SciPy references for the distance family: exact EDT (per image) and the paper's cost, Eq. 4-5."""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def edt_ref(masks, ndim: int = 2, inside: bool = False) -> np.ndarray:
    """float64 EDT per image/volume of a (..., *spatial) batch; +inf for an image without any site."""
    m = np.asarray(masks) != 0
    spatial = m.shape[-ndim:]
    flat = m.reshape((-1,) + spatial)
    out = np.empty(flat.shape, dtype=np.float64)
    for i, img in enumerate(flat):
        sites = ~img if inside else img
        if not sites.any():
            out[i] = np.inf
        else:
            # scipy: distance of each nonzero element to the nearest zero, so hand it the non-sites
            out[i] = ndimage.distance_transform_edt(~sites)
    return out.reshape(m.shape)


def edt_brute(mask, inside: bool = False) -> np.ndarray:
    """O(N^2) brute force for tiny 2D/3D arrays (independent of SciPy)."""
    m = np.asarray(mask) != 0
    sites = np.argwhere(~m if inside else m)
    pts = np.indices(m.shape).reshape(m.ndim, -1).T
    if len(sites) == 0:
        return np.full(m.shape, np.inf)
    d2 = ((pts[:, None, :] - sites[None, :, :]) ** 2).sum(-1).min(1)
    return np.sqrt(d2).reshape(m.shape)


def directed_cost_ref(source, target, delta: float = 1.5) -> float:
    """Eq. 4: d(S, T) = sum S * D(T) / (sum S)^delta; 0 for an empty S, +inf for non-empty S, empty T."""
    s = np.asarray(source) != 0
    n = s.sum()
    if n == 0:
        return 0.0
    d = edt_ref(target[None])[0]
    return float(d[s].sum() / float(n) ** delta)


def silhouette_cost_ref(model_masks, observed_masks, delta: float = 1.5):
    """Eq. 5: E = sum_k d(S_m^k, S^k) + d(S^k, S_m^k); returns (total, per_camera (K,))."""
    mm = np.asarray(model_masks)
    om = np.asarray(observed_masks)
    if mm.ndim == 2:
        mm, om = mm[None], om[None]
    per = np.array([directed_cost_ref(a, b, delta) + directed_cost_ref(b, a, delta) for a, b in zip(mm, om)])
    return float(per.sum()), per
