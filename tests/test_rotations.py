"""warpfit.body.rotations against SciPy, at random angles and the edge cases (0, tiny, pi)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from warpfit.body.rotations import (align, matrix_to_rotvec, rodrigues, rot_x, rot_z, rotation_between,
                                    rotvec_to_matrix)


def _rotvecs(rng):
    axes = rng.normal(size=(60, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0.0, np.pi, 40), 10.0 ** rng.uniform(-11, -5, 10),
                             np.pi - 10.0 ** rng.uniform(-9, -3, 5), [0.0, 0.0, np.pi, np.pi, np.pi]])
    return axes * angles[:, None]


@pytest.mark.parametrize("series_below", [1e-6, 1e-4])
def test_both_rodrigues_forms_match_scipy(rng, series_below):
    r = _rotvecs(rng)
    want = Rotation.from_rotvec(r).as_matrix()
    np.testing.assert_allclose(rodrigues(r, series_below=series_below), want, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.stack([rotvec_to_matrix(x) for x in r]), want, rtol=0, atol=2e-15)
    bad = rodrigues(r, series_below=series_below)
    bad[:, 0, 2] *= -1.0  # negative control: a sign error in one skew entry
    assert not np.allclose(bad[:40], want[:40], atol=1e-6)


def test_matrix_to_rotvec_inverts(rng):
    r = _rotvecs(rng)[:45]  # away from pi, where r and -r are the same rotation
    np.testing.assert_allclose(matrix_to_rotvec(rodrigues(r)), r, rtol=0, atol=1e-9)
    np.testing.assert_allclose(matrix_to_rotvec(rotvec_to_matrix(r[0])), r[0], rtol=0, atol=1e-12)


def test_rotation_between_and_align(rng):
    for a, b in rng.normal(size=(20, 2, 3)):
        R = align(a, b)
        np.testing.assert_allclose(R @ (a / np.linalg.norm(a)), b / np.linalg.norm(b), atol=1e-12)
        r = rotation_between(a, b)
        angle = np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))
        assert np.linalg.norm(r) == pytest.approx(angle, abs=1e-12)  # the smallest rotation
        assert abs(np.dot(r, a)) < 1e-9 and abs(np.dot(r, b)) < 1e-9  # about an axis normal to both
    a = np.array([0.3, -0.2, 0.9])
    np.testing.assert_array_equal(rotation_between(a, 2.0 * a), np.zeros(3))
    np.testing.assert_allclose(align(a, -a) @ a, -a, atol=1e-12)  # opposite: half a turn
    assert np.linalg.norm(rotation_between(a, -a)) == pytest.approx(np.pi)


def test_axis_rotations():
    np.testing.assert_allclose(rot_x(90.0) @ [0.0, 0.0, 1.0], [0.0, -1.0, 0.0], atol=1e-15)  # leans forward (-y)
    np.testing.assert_allclose(rot_z(np.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
