"""Camera projection and bird's-eye view: round trips and agreement with the homography."""

from __future__ import annotations

import numpy as np
import pytest

from lanebench.camera import BevSpec, BirdsEyeView, Camera, Intrinsics, Mount


def cameras() -> list[Camera]:
    return [
        Camera(Intrinsics(640, 480, 400.0, 400.0, 320.0, 240.0), Mount(0.1, 0.0, 0.18, 22.0, 0.0, 0.0)),
        Camera(
            Intrinsics(640, 480, 420.0, 410.0, 318.0, 244.0, (-0.2, 0.05, 0.001, -0.001, 0.0)),
            Mount(0.05, 0.02, 0.25, 15.0, 3.0, -2.0),
        ),
    ]


@pytest.mark.parametrize("camera", cameras())
def test_ground_point_round_trip_under_a_millimetre(camera: Camera) -> None:
    rng = np.random.default_rng(0)
    ground = np.column_stack([rng.uniform(0.4, 1.5, 200), rng.uniform(-0.4, 0.4, 200)])
    uv, front = camera.vehicle_to_pixel(ground)
    assert front.all()
    back, hit = camera.pixel_to_ground(uv)
    assert hit.all()
    assert np.abs(back - ground).max() < 1e-3


def test_known_point_projects_to_expected_pixel() -> None:
    # Level camera (pitch 0) 0.2 m high: a ground point 1 m ahead appears fx*0.2/1 below the centre.
    cam = Camera(Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0), Mount(0.0, 0.0, 0.2, 0.0, 0.0, 0.0))
    uv, _ = cam.vehicle_to_pixel(np.array([[1.0, 0.0], [1.0, 0.1]]))
    np.testing.assert_allclose(uv[0], [320.0, 240.0 + 100.0], atol=1e-9)
    assert uv[1, 0] < 320.0  # a point to the left (+y) appears left in the image (u -> -y)


def test_pitch_down_moves_horizon_up_and_roll_is_clockwise() -> None:
    k = Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)
    level = Camera(k, Mount(0.0, 0.0, 0.2, 0.0, 0.0, 0.0))
    down = Camera(k, Mount(0.0, 0.0, 0.2, 10.0, 0.0, 0.0))
    p = np.array([[2.0, 0.0]])
    assert down.vehicle_to_pixel(p)[0][0, 1] < level.vehicle_to_pixel(p)[0][0, 1]
    rolled = Camera(k, Mount(0.0, 0.0, 0.2, 0.0, 0.0, 5.0))
    # rolling the camera clockwise (seen from behind) turns the image content counter-clockwise:
    # a ground point on the left then appears lower in the image than its mirror on the right
    pts = np.array([[2.0, 0.5], [2.0, -0.5]])
    uv, _ = rolled.vehicle_to_pixel(pts)
    assert uv[0, 1] > uv[1, 1] + 5.0
    uv0, _ = level.vehicle_to_pixel(pts)
    assert abs(uv0[0, 1] - uv0[1, 1]) < 1e-9


def test_bev_homography_matches_pixel_mapping() -> None:
    cam = cameras()[0]
    bev = BirdsEyeView(cam, BevSpec())
    ground = np.array([[0.6, 0.1], [1.2, -0.3], [0.3, 0.0]])
    uv, _ = cam.vehicle_to_pixel(ground)
    h = np.column_stack([uv, np.ones(len(uv))]) @ bev.homography.T
    np.testing.assert_allclose(h[:, :2] / h[:, 2:], bev.spec.vehicle_to_pixel(ground), atol=1e-6)


def test_bev_warp_places_a_painted_point() -> None:
    cam = cameras()[0]
    spec = BevSpec(resolution=0.01)
    bev = BirdsEyeView(cam, spec)
    img = np.zeros((480, 640, 3), np.uint8)
    uv, _ = cam.vehicle_to_pixel(np.array([[0.8, 0.2]]))
    u, v = np.round(uv[0]).astype(int)
    img[v - 3 : v + 4, u - 3 : u + 4] = 255
    out = bev.warp(img)[..., 0]
    r, c = np.unravel_index(np.argmax(out), out.shape)
    np.testing.assert_allclose(spec.pixel_to_vehicle(np.array([c]), np.array([r]))[0], [0.8, 0.2], atol=0.02)
    assert not bev.valid[0, 0] or bev.valid.mean() < 1.0  # the near corners are outside the view
