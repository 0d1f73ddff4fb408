"""The skeletons a frame starts from: the hull's, and on a coarse first-frame hull one carved again around the body."""

from __future__ import annotations

import contextvars
import warnings

import numpy as np

from ..capture.views import Views
from ..errors import WarpfitError
from ..runtime import worker
from . import (
    skeleton as skeleton_module,  # called through the module, so a test can stand in for the search
)
from .visual_hull import default_min_views

RECARVE_CHOICES = (False, True, "both")
# set while a tracked frame's skeleton is requested: frame_skeleton then does the device part (the hull's inside
# distance) and hands back the rest as a function, run in the worker thread
_DEFER = contextvars.ContextVar("warpfit_defer_skeleton", default=False)


class PendingSkeleton:
    """A tracked frame's hull skeleton whose host part (medial graph, labellings, embedding, arm search: NumPy
    and SciPy, no device work) runs in a worker thread while the frame is tracked. :meth:`get` waits for it."""

    def __init__(self, job):
        self._future = worker("skeleton").submit(job)
        self._done = None

    def get(self, frame: int):
        """The skeleton, or None (with a warning, once) when its extraction failed: tracking goes on without."""
        if self._done is None:
            try:
                self._done = (self._future.result(),)
            except WarpfitError as exc:
                warnings.warn(f"frame {frame:06d}: hull skeleton failed ({exc}); tracking goes on without it",
                              stacklevel=3)
                self._done = (None,)
        return self._done[0]


class LazySkeleton(PendingSkeleton):
    """A tracked frame's hull skeleton extracted only when it is asked for (tracking lost): ``job()`` runs at the
    first :meth:`get`, on the caller's thread; :attr:`started` says whether anyone asked."""

    def __init__(self, job):
        self._job, self._done = job, None

    @property
    def started(self) -> bool:
        return self._done is not None

    def get(self, frame: int):
        if self._done is None:
            try:
                self._done = (resolve_skeleton(self._job(), frame),)
            except WarpfitError as exc:
                warnings.warn(f"frame {frame:06d}: hull skeleton failed ({exc}); tracking goes on without it",
                              stacklevel=3)
                self._done = (None,)
        return self._done[0]


def resolve_skeleton(skel, frame: int, *, extract: bool = True):
    """``skel`` itself, or a :class:`PendingSkeleton`'s result (None when it failed). extract=False: a
    :class:`LazySkeleton` nobody asked for stays unextracted (returns None)."""
    if isinstance(skel, LazySkeleton) and not extract and not skel.started:
        return None
    return skel.get(frame) if isinstance(skel, PendingSkeleton) else skel


def frame_skeleton(grid, *, up=None, device=None, views: Views | None = None, min_views: int | None = None,
                   tolerance: int = 0, arm_grid: str | None = None):
    """Template skeleton embedded in the hull (:class:`warpfit.hull.skeleton.SkeletonResult`); up: (3,) or None
    (+z). With ``views`` (the frame's cleaned masks and cameras) a hull too coarse for the limbs is carved again
    around the body first, with the hull's min_views and tolerance (:func:`warpfit.hull.skeleton.tight_hull`).
    arm_grid: as :func:`~warpfit.hull.skeleton.extract_skeleton`'s."""
    up = (0.0, 0.0, 1.0) if up is None else up
    if views is None:
        kw = {} if arm_grid is None else {"arm_grid": arm_grid}
        if _DEFER.get():
            kw["defer"] = True
        return skeleton_module.extract_skeleton(grid, up=up, device=device, **kw)
    min_views = default_min_views(len(views)) if min_views is None else int(min_views)
    return skeleton_module.extract_skeleton(grid, up=up, device=device, masks=views.masks,
                                            cameras=list(views.cameras), min_views=min_views,
                                            tolerance=int(tolerance))


def skeletons_for_frame(grid, views: Views, *, recarve, up=None, device=None, min_views: int | None = None,
                        tolerance: int = 0, first: bool = True, tracked_skeleton=None) -> list:
    """The skeletons a frame starts from, by ``recarve``: False, [the hull's]; True, [the re-carved tight hull's];
    "both", on a first frame whose hull is coarse enough to be carved again (:func:`~warpfit.hull.skeleton.
    tight_hull`), [the hull's, the tight hull's], else [the hull's]. A tracked frame (``first=False``) uses the
    hull's only. A skeleton that fails is left out when another is found; when every one fails, the hull's error
    is raised. tracked_skeleton: what ``first=False`` gave on the same frame (a tracked frame fitted again from
    scratch), not extracted again. A tracked frame's skeleton may come back as a :class:`PendingSkeleton`
    (:func:`resolve_skeleton`)."""
    if tracked_skeleton is not None and (recarve != "both" or not first):
        return [tracked_skeleton]
    if recarve is True:
        return [frame_skeleton(grid, up=up, device=device, views=views, min_views=min_views, tolerance=tolerance)]
    if not first:
        # tracking needs the skeleton only when it is lost, the outputs at the frame's end: the host part runs
        # in the worker meanwhile (resolve_skeleton waits for it)
        token = _DEFER.set(True)
        try:
            sk = frame_skeleton(grid, up=up, device=device)
        finally:
            _DEFER.reset(token)
        return [PendingSkeleton(sk) if callable(sk) else sk]
    if recarve != "both":
        return [frame_skeleton(grid, up=up, device=device)]
    min_views = default_min_views(len(views)) if min_views is None else int(min_views)
    tight = skeleton_module.tight_hull(grid, views.masks, list(views.cameras), min_views=min_views,
                                       tolerance=int(tolerance), device=device)
    # the tight hull is extracted as it is (not handed the views, which would carve it again), with the arm
    # search a re-carved extraction picks
    runs = [(grid, None)] + ([] if tight is grid else [(tight, skeleton_module.arm_grid_for(views.cameras))])
    out, error = [], None
    for g, arms in runs:
        try:
            if arms is None and tracked_skeleton is not None:
                sk = tracked_skeleton
            else:
                sk = frame_skeleton(g, up=up, device=device, **({} if arms is None else {"arm_grid": arms}))
        except WarpfitError as exc:
            error = error or exc
            continue
        if arms is not None and isinstance(getattr(sk, "diagnostics", None), dict):
            sk.diagnostics["recarved"] = True  # carved again here, before extract_skeleton saw it
        out.append(sk)
    if not out:
        raise error
    return out


def skeleton_joints(skel) -> dict:
    """name -> (3,) float64 from a :class:`~warpfit.hull.skeleton.SkeletonResult` (its ``joints``) or a dict."""
    joints = getattr(skel, "joints", skel)
    return {k: np.asarray(v, np.float64).reshape(3) for k, v in dict(joints).items() if not k.startswith("_")}
