"""The bridge's float pose composition agrees with robopocket_ros.geometry's matrices."""

from __future__ import annotations

import numpy as np

from robopocket_ros.bridge.poses import arkit_to_world7, tcp_from_arkit_camera7
from robopocket_ros.geometry import arkit_to_world, matrix_from_pose7, tcp_from_arkit_camera


def _random_pose(rng: np.random.Generator) -> tuple[float, ...]:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return (*rng.uniform(-2, 2, 3), *q)


def test_tcp_from_arkit_camera7_matches_the_matrix_composition():
    rng = np.random.default_rng(5)
    for _ in range(200):
        camera, tcp = _random_pose(rng), _random_pose(rng)
        got = matrix_from_pose7(tcp_from_arkit_camera7(camera, tcp))
        want = tcp_from_arkit_camera(matrix_from_pose7(camera), matrix_from_pose7(tcp))
        np.testing.assert_allclose(got, want, atol=1e-12)


def test_arkit_to_world7_matches_arkit_to_world():
    rng = np.random.default_rng(6)
    for _ in range(50):
        pose = _random_pose(rng)
        np.testing.assert_allclose(matrix_from_pose7(arkit_to_world7(pose)),
                                   arkit_to_world(matrix_from_pose7(pose)), atol=1e-12)


def test_composed_quaternion_has_non_negative_w():
    rng = np.random.default_rng(7)
    assert all(tcp_from_arkit_camera7(_random_pose(rng), _random_pose(rng))[6] >= 0
               for _ in range(100))
