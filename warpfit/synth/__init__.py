"""Synthetic multi-view captures with ground truth (the test bed of every later stage): the scene, bodies and
cameras in :mod:`.scene`, the mask noise in :mod:`.noise`.

A random body of the model (shape ~ N(0, 1) per component, clipped to +-2.5 sigma) in a random pose of
:data:`warpfit.body.poses.POSE_KINDS` (or a walking sequence), turned by a random yaw about world z and placed
within +-0.3 m of the origin with its lowest vertex on the floor (z = 0); N cameras on a ring (radius
3.5-4.5 m, height 1.0-2.5 m, evenly spread azimuths with jitter) look at it, each with a focal length that
makes the person fill 60-80 % of the image height (the MPI08 rig: square images). Masks come from
:func:`warpfit.ops.rasterize_masks`; ``noise="realistic"`` imitates background subtraction, and each preset of
:data:`.noise.PRESETS` adds one harder kind of real mask error (floor shadow, wobble, holes, one-view blobs,
a missing part, under-segmented hands and feet, a camera out of sync, a camera miscalibrated).
``body="offfamily"`` deforms the drawn body beyond what the model's PCA can express (:mod:`.bodies`: smooth
random patches, belly/breast/upper-back bulges, a bun or ponytail, fingers drawn together); the ground truth is
the deformed body.

In memory: :func:`make_capture` -> :class:`SynthCapture`. On disk: :func:`synthesize` writes the capture
folder of FORMATS.md (``cameras.json``, ``intri.yml`` + ``extri.yml``, ``masks/<cam>/<frame>.png``,
``gt/<frame>/body.ply | joints.json | params.json``), one frame at a time, every file atomically.

Randomness: one ``np.random.SeedSequence(seed)`` spawns independent streams for the body, the pose, the
cameras and the noise, so ``noise="realistic"`` sees exactly the body and cameras of ``noise="none"``.
No global random state is used.
"""

from .bodies import BODY_KINDS, SynthBody, make_body
from .noise import add_realistic_noise
from .scene import (
                    FPS,
                    MOTIONS,
                    NOISE_KINDS,
                    WALK_CIRCLE_RADIUS_M,
                    WALK_SPEED_M_S,
                    GroundTruth,
                    SynthCapture,
                    make_capture,
                    place_cameras,
                    synthesize,
)

__all__ = ["BODY_KINDS", "FPS", "MOTIONS", "NOISE_KINDS", "WALK_CIRCLE_RADIUS_M", "WALK_SPEED_M_S", "GroundTruth",
           "SynthBody", "SynthCapture", "add_realistic_noise", "make_body", "make_capture", "place_cameras",
           "synthesize"]
