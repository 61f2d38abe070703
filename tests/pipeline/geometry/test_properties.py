"""Property tests (hypothesis) of the coordinate conversions and of projection and
back-projection: round trips, and invariants checked against formulas written here (the
distance from the centre is R + h; the seed's xi, eta, zeta are y, z, x in its unit; ME and PA
differ by a rotation of about 0.02 deg; a ray through a projected point passes through it)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from pipeline.geometry.camera import FrameCamera, Pose, project_world, rays_world
from pipeline.geometry.selenography import (
    latlon_to_xyz,
    me_to_pa,
    pa_to_me,
    seed_to_xyz,
    wrap_lon_deg,
    xyz_to_latlon,
    xyz_to_seed,
)

R = 1737.4
SEED_R = 1738.1
FAST = settings(max_examples=60, deadline=None, database=None)

lat_st = st.floats(-89.9, 89.9)
lon_st = st.floats(-720.0, 720.0)
h_st = st.floats(-20.0, 500.0)
xyz_st = st.tuples(*[st.floats(-5000.0, 5000.0)] * 3).filter(
    lambda v: np.hypot(v[0], v[1]) > 1e-3)


@FAST
@given(lat_st, lon_st, h_st)
def test_latlon_height_round_trip(lat, lon, h):
    xyz = latlon_to_xyz(lat, lon, h)
    assert abs(np.linalg.norm(xyz) - (R + h)) < 1e-9 * (R + abs(h))
    # the formula by hand: x towards 0N 0E, z to the north pole
    la, lo = np.radians(lat), np.radians(lon)
    np.testing.assert_allclose(xyz, (R + h) * np.array([np.cos(la) * np.cos(lo),
                                                        np.cos(la) * np.sin(lo), np.sin(la)]),
                               atol=1e-9)
    lat2, lon2, h2 = xyz_to_latlon(xyz)
    assert abs(lat2 - lat) < 1e-9 and abs(h2 - h) < 1e-7
    assert -180.0 <= lon2 < 180.0
    d = (lon2 - lon) % 360.0
    assert min(d, 360.0 - d) < 1e-9


@FAST
@given(xyz_st)
def test_xyz_latlon_xyz_round_trip(v):
    xyz = np.array(v)
    lat, lon, h = xyz_to_latlon(xyz)
    np.testing.assert_allclose(latlon_to_xyz(lat, lon, h), xyz, atol=1e-8)


@FAST
@given(st.floats(-1e4, 1e4))
def test_wrapped_longitudes_are_half_open_and_congruent(lon):
    w = float(wrap_lon_deg(lon))
    assert -180.0 <= w < 180.0
    d = (w - lon) % 360.0
    assert min(d, 360.0 - d) < 1e-9


@FAST
@given(xyz_st)
def test_seed_coordinates_are_y_z_x_in_the_seed_unit(v):
    xyz = np.array(v)
    xez = xyz_to_seed(xyz)
    np.testing.assert_allclose(xez, np.array([v[1], v[2], v[0]]) / SEED_R, rtol=1e-12,
                               atol=1e-15)
    np.testing.assert_allclose(seed_to_xyz(xez), xyz, atol=1e-9)


@FAST
@given(xyz_st)
def test_me_pa_round_trip_is_a_small_rotation(v):
    xyz = np.array(v)
    pa = me_to_pa(xyz)
    np.testing.assert_allclose(pa_to_me(pa), xyz, atol=1e-8)
    n = np.linalg.norm(xyz)
    assert abs(np.linalg.norm(pa) - n) < 1e-9 * n
    ang = np.degrees(np.arccos(np.clip(pa @ xyz / n**2, -1, 1)))
    assert ang < 0.05  # the ME/PA rotation is about 0.02 deg


#: cameras whose image lies inside the domain where the radial distortion is invertible:
#: focal lengths of at least 0.8 x the image size (corner radius <= 1.41) and k1 >= -0.05
#: (the fold of r (1 + k1 r^2) at r = 2.58, where it reaches 1.72)
cam_st = st.builds(
    lambda w, h, ffx, ffy, cx, cy, k1, p1, p2: FrameCamera(w, h, ffx * w, ffy * h, cx * w,
                                                           cy * h, k1=k1, p1=p1, p2=p2),
    st.integers(64, 4096), st.integers(64, 4096), st.floats(0.8, 5.0), st.floats(0.8, 5.0),
    st.floats(0.2, 0.8), st.floats(0.2, 0.8), st.floats(-0.05, 0.1), st.floats(-1e-3, 1e-3),
    st.floats(-1e-3, 1e-3))


@FAST
@given(cam_st, st.floats(0.05, 0.95), st.floats(0.05, 0.95))
def test_unproject_then_project_returns_the_pixel(cam, fu, fv):
    uv = np.array([[fu * cam.width, fv * cam.height]])
    ray = cam.unproject(uv)
    assert abs(np.linalg.norm(ray) - 1.0) < 1e-12 and ray[0, 2] > 0
    np.testing.assert_allclose(cam.project(ray * 37.0), uv, atol=1e-6)


@FAST
@given(cam_st, st.tuples(*[st.floats(-np.pi, np.pi)] * 3), st.tuples(*[st.floats(-0.4, 0.4)] * 2),
       st.floats(5.0, 300.0))
def test_a_ray_through_a_projected_world_point_passes_through_it(cam, rv, xy, depth):
    Rm = Rotation.from_rotvec(rv).as_matrix()
    pose = Pose.from_center(Rm, [R + 100.0, 0.0, 0.0])
    X = pose.center_km + Rm.T @ (np.array([xy[0], xy[1], 1.0]) * depth)
    uv, front = project_world(cam, pose, X[None])
    if not np.all(np.isfinite(uv)):
        return
    assert front[0]
    o, d = rays_world(cam, pose, uv)
    v = X - o[0]
    np.testing.assert_allclose(d[0], v / np.linalg.norm(v), atol=1e-7)


def test_unproject_refuses_a_pixel_no_ray_projects_to():
    cam = FrameCamera(64, 669, 100.0, 101.0, 32.0, 167.25, k1=-0.0625)
    # y_d = 1.66 lies beyond the largest distorted radius, 1.54 at r = 2.31: no ray
    ray = cam.unproject([[32.0, 334.5]])
    assert not np.any(np.isfinite(ray))
