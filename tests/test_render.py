"""warpfit.output.render: the body pictures (body.png), against NumPy references of coverage, shading and draw order."""

import numpy as np
import pytest

from warpfit.errors import ShapeError
from warpfit.output.render import BACKGROUND_RGB, body_picture, render_view, view_axes

@pytest.fixture(scope="module")
def model():
    from warpfit.body.model import BodyModel

    return BodyModel.load()


FRONT_Z = (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]))  # look along +z


def _square(centre, half, z, tilt=0.0):
    """Two counter-clockwise triangles (seen from -z, the viewer of FRONT_Z) of a square, tilted about x."""
    cx, cy = centre
    c, s = np.cos(tilt), np.sin(tilt)
    corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
    v = np.array([[cx + x, cy + y * c, z + y * s] for x, y in corners])
    return v, np.array([[0, 2, 1], [0, 3, 2]])  # normal towards -z (the viewer)


def _painted(img):
    return np.any(img != np.array(BACKGROUND_RGB, np.uint8), axis=2)


def test_a_sphere_covers_its_disc(device):
    """Coverage against the NumPy reference: pixel centres inside the projected circle (only a one-pixel band at
    the outline may differ)."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    h = 101
    img = render_view(s.vertices, s.faces, FRONT_Z, height=h, margin=0.1, device=device)
    assert img.shape[0] == h and img.dtype == np.uint8
    w = img.shape[1]
    r = h * 0.8 / 2.0
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    ref = (xx - w / 2.0) ** 2 + (yy - h / 2.0) ** 2 <= r * r
    got = _painted(img)
    band = np.abs(np.hypot(xx - w / 2.0, yy - h / 2.0) - r) < 1.5
    assert np.array_equal(got[~band], ref[~band])
    assert abs(got.sum() - ref.sum()) / ref.sum() < 0.03
    # Lambert shading: the centre (facing the viewer) is brighter than the rim, the light comes from above
    assert img[h // 2, w // 2].mean() > img[h // 2, int(w / 2 - 0.9 * r)].mean()
    assert img[int(h / 2 - 0.7 * r), w // 2].mean() > img[int(h / 2 + 0.7 * r), w // 2].mean() + 20


def test_a_face_seen_from_behind_gets_the_ambient_shade(device):
    v, f = _square((0.0, 0.0), 1.0, 0.0)
    front = render_view(v, f, FRONT_Z, height=40, device=device)
    back = render_view(v, f[:, ::-1], FRONT_Z, height=40, device=device)  # the same square facing away
    assert _painted(front).mean() > 0.5 and np.array_equal(_painted(front), _painted(back))
    c = (20, front.shape[1] // 2)
    np.testing.assert_allclose(back[c], np.round(0.3 * np.array([196.0, 170.0, 150.0])), atol=1)
    assert front[c].mean() > 2 * back[c].mean()


def test_near_faces_are_drawn_over_far_ones(device):
    """A small tilted square (darker) in front of a large square facing the viewer: its shade at the centre;
    moved behind the large one, the large one's shade (negative control)."""
    big_v, big_f = _square((0.0, 0.0), 1.0, 1.0)
    for z_small, expect_small in ((0.0, True), (2.0, False)):
        sm_v, sm_f = _square((0.0, 0.0), 0.3, z_small, tilt=1.1)
        v = np.concatenate([big_v, sm_v])
        f = np.concatenate([big_f, sm_f + len(big_v)])
        img = render_view(v, f, FRONT_Z, height=61, margin=0.0, device=device)
        alone = render_view(big_v, big_f, FRONT_Z, height=61, margin=0.0, device=device)
        c = (img.shape[0] // 2, img.shape[1] // 2)
        differs = not np.array_equal(img[c], alone[c])
        assert differs == expect_small, (img[c], alone[c])


def test_view_axes_follow_the_body(model):
    """front looks at the subject's face: its forward is where the toes point; turned by a yaw, the axes turn."""
    body = model.forward()
    v = np.asarray(body.vertices)
    j = body.canonical_joints
    toes = v[v[:, 2] < 0.04].mean(axis=0) - 0.5 * (np.asarray(j["left_ankle"]) + np.asarray(j["right_ankle"]))
    toes[2] = 0.0
    toes /= np.linalg.norm(toes)
    right, down, depth = view_axes(j)["front"]
    assert -depth @ toes > 0.9 and down @ np.array([0, 0, 1.0]) == pytest.approx(-1.0)
    assert right @ (np.asarray(j["left_hip"]) - np.asarray(j["right_hip"])) > 0  # its left on the viewer's right
    yaw = 0.7
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1.0]])
    turned = {n: rz @ np.asarray(p) for n, p in j.items()}
    for view in ("front", "side"):
        for a, b in zip(view_axes(j)[view], view_axes(turned)[view]):
            np.testing.assert_allclose(rz @ a, b, atol=1e-12)
    # no hips: world x as the subject's left, any up
    r2, d2, _ = view_axes(None, up=(0, 1.0, 0))["front"]
    np.testing.assert_allclose(r2, [1, 0, 0]) and np.testing.assert_allclose(d2, [0, -1, 0])


def test_body_picture_front_and_side(model):
    body = model.forward()
    img = body_picture(body.vertices, model.faces, body.canonical_joints, height=120)
    assert img.shape[0] == 120 and img.shape[2] == 3
    gap = np.nonzero(np.all(img == 235, axis=(0, 2)))[0]
    body = np.nonzero((_painted(img) & np.any(img != 235, axis=2)).any(axis=0))[0]
    assert len(gap) >= 2 and np.ptp(gap) == len(gap) - 1  # one separating strip
    assert body.min() < gap.min() and body.max() > gap.max()  # a body on each side of it
    # A-pose arms: the front view is wider than the side view
    assert gap.min() > img.shape[1] - gap.max()


def test_empty_and_bad_meshes():
    blank = render_view(np.zeros((0, 3)), np.zeros((0, 3), int), FRONT_Z, height=16)
    assert blank.shape == (16, 16, 3) and not _painted(blank).any()
    v, f = _square((0.0, 0.0), 1.0, 0.0)
    with pytest.raises(ShapeError, match="faces"):
        render_view(v, f + 10, FRONT_Z)
    with pytest.raises(ShapeError, match="vertices"):
        render_view(v[:, :2], f, FRONT_Z)
    bad = v.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ShapeError, match="finite"):
        render_view(bad, f, FRONT_Z)
