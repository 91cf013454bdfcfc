"""Box geometry: the (x, y, z, w, l, h, yaw) convention, faces, visibility, ray casting."""

from __future__ import annotations

import numpy as np
import pytest

from deeperradar.training.data.boxes import (
    box_corners,
    box_faces,
    check_boxes,
    points_in_boxes,
    ray_box_intersect,
    visible_faces,
    wrap_angle,
)

# A car 20 m ahead, 2 m to the left, heading +x: l along x, w along y.
CAR = np.array([[20.0, 2.0, 0.1, 1.8, 4.5, 1.5, 0.0]])


def test_corners_follow_the_convention() -> None:
    c = box_corners(CAR)[0]  # (8, 3)
    assert np.allclose(c.min(axis=0), [17.75, 1.1, -0.65])
    assert np.allclose(c.max(axis=0), [22.25, 2.9, 0.85])
    assert np.allclose(c[0], [22.25, 2.9, -0.65])  # front-left-bottom first
    turned = CAR.copy()
    turned[0, 6] = np.pi / 2  # heading +y: now l lies along y
    ct = box_corners(turned)[0]
    assert np.allclose(np.ptp(ct, axis=0), [1.8, 4.5, 1.5])


def test_faces_and_visibility_from_the_sensor() -> None:
    centre, normal, u, v = box_faces(CAR)
    assert centre.shape == normal.shape == u.shape == v.shape == (1, 6, 3)
    assert np.allclose(centre[0, 1], [17.75, 2.0, 0.1])  # back face towards the radar
    assert np.allclose(normal[0, 3], [0.0, -1.0, 0.0])  # right face
    vis = visible_faces(CAR)[0]
    # From the origin (behind and right of the car, between its bottom and top): back, right.
    assert vis.tolist() == [False, True, False, True, False, False]
    assert visible_faces(CAR, sensor=(0.0, 0.0, 5.0))[0, 4]  # from above: the roof too
    oncoming = CAR.copy()
    oncoming[0, 6] = np.pi
    assert visible_faces(oncoming)[0, 0]  # its front now faces us


def test_ray_box_intersection_distance_and_face() -> None:
    dirs = np.array([[1.0, 0.1, 0.005], [1.0, -0.5, 0.0], [-1.0, 0.0, 0.0]])  # (3, 3)
    t, face = ray_box_intersect(np.zeros(3), dirs, CAR)
    assert np.isclose(t[0, 0], 17.75) and face[0, 0] == 1  # enters through the back
    assert np.isinf(t[1, 0]) and face[1, 0] == -1  # misses
    assert np.isinf(t[2, 0])  # box behind the ray
    t_in, _ = ray_box_intersect(CAR[0, :3], dirs[:1], CAR)
    assert t_in[0, 0] == 0.0  # starting inside


def test_points_in_boxes_and_checks() -> None:
    pts = np.array([[20.0, 2.0, 0.1], [20.0, 3.0, 0.1], [25.0, 2.0, 0.0]])
    assert points_in_boxes(pts, CAR)[:, 0].tolist() == [True, False, False]
    assert points_in_boxes(pts, CAR, margin=0.2)[:, 0].tolist() == [True, True, False]
    assert check_boxes(np.zeros(0)).shape == (0, 7)
    with pytest.raises(ValueError, match=r"\(M, 7\)"):
        check_boxes(np.zeros((2, 6)))
    with pytest.raises(ValueError, match="> 0"):
        check_boxes([[1, 0, 0, 0, 4, 1.5, 0]])
    assert np.allclose(
        wrap_angle([np.pi, 3 * np.pi / 2, 18.83]), [-np.pi, -np.pi / 2, 18.83 - 6 * np.pi]
    )
