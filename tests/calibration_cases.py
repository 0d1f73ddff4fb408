"""Shared by test_calibration.py and test_calibration_capture.py."""

from pathlib import Path

import numpy as np
import pytest
from warpfit.capture.cameras import Camera, look_at

DEMO = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "pose2sim_demo"
needs_demo = pytest.mark.skipif(not DEMO.is_dir(), reason=f"the real recording is not here ({DEMO})")


def make_cameras(rng, n=4, width=640, height=480, k3=True):
    cams = []
    for i in range(n):
        az = 2 * np.pi * i / n + rng.uniform(-0.2, 0.2)
        dist = rng.uniform(-0.05, 0.05, 5)
        if not k3:
            dist[4] = 0.0
        cams.append(look_at(f"cam{i:02d}", [3 * np.cos(az), 3 * np.sin(az), rng.uniform(1, 2)], [0, 0, 1],
                            width=width + 2 * i, height=height, focal=rng.uniform(400, 700), dist=dist))
    return cams


def assert_same(a, b, atol=1e-9):
    assert [c.name for c in a] == [c.name for c in b]
    for x, y in zip(a, b):
        assert (x.width, x.height) == (y.width, y.height)
        for attr in ("K", "R", "t", "dist"):
            np.testing.assert_allclose(getattr(x, attr), getattr(y, attr), atol=atol, err_msg=f"{x.name}.{attr}")


def one_error_line(main, argv, capsys):
    status = main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("warpfit: error:")]
    assert status == 2, err
    assert len(lines) == 1, err
    return lines[0]


def qca_text(cams, left=0, top=0, marker_camera=True) -> str:
    """A Qualisys export of OpenCV cameras, written from the layout the reader documents (inverse of its maps)."""
    flip = np.diag([1.0, -1.0, -1.0])
    out = ['<?xml version="1.0"?>\n<calibration source="test" type="regular">\n<results std-dev="0."/>\n<cameras>\n']
    for c in cams:
        M = flip @ c.R
        pos = 1000 * c.center
        out.append(f'<camera active="1" avg-residual="0.4" model="none" serial="{c.name}">\n'
                   f'<fov_video left="{left}" top="{top}" right="{left + c.width - 1}" bottom="{top + c.height - 1}"/>\n'
                   f'<transform x="{float(pos[0])!r}" y="{float(pos[1])!r}" z="{float(pos[2])!r}" '
                   + " ".join(f'r{i + 1}{j + 1}="{float(M[i, j])!r}"' for i in range(3) for j in range(3)) + '/>\n'
                   f'<intrinsic focalLengthU="{float(64 * c.K[0, 0])!r}" focalLengthV="{float(64 * c.K[1, 1])!r}" '
                   f'centerPointU="{float(64 * (c.K[0, 2] + left))!r}" centerPointV="{float(64 * (c.K[1, 2] + top))!r}" '
                   f'radialDistortion1="{float(64 * c.dist[0])!r}" radialDistortion2="{float(64 * c.dist[1])!r}" '
                   f'radialDistortion3="0.0" tangentalDistortion1="{float(64 * c.dist[2])!r}" '
                   f'tangentalDistortion2="{float(64 * c.dist[3])!r}" skew="0"/>\n</camera>\n')
    if marker_camera:
        out.append('<camera active="1" model="Oqus 700+" serial="m1"><fov_video left="0" top="0" right="9" '
                   'bottom="9"/></camera>\n')
    out.append("</cameras>\n</calibration>\n")
    return "".join(out)


def named(cams, names):
    return [Camera(n, c.width, c.height, c.K, c.R, c.t, c.dist) for n, c in zip(names, cams)]
