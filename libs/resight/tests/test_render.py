"""resight.render against an independent ray caster (Open3D RaycastingScene) on a small box scene."""

from __future__ import annotations

import math

import numpy as np
import open3d as o3d
import pytest
from resight.geometry import body_pose, camera_from_body, intrinsics, inv_T, make_T, rot_z
from resight.render import PointMap, View, lift, predict, render, render_batch

INTR = intrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)


class BoxScene:
    """A 4 x 3 x 2.5 m room (inward faces) with one crate; colour is a function of the hit point."""

    def __init__(self) -> None:
        room = o3d.geometry.TriangleMesh.create_box(4.0, 3.0, 2.5)
        room.translate((-1.0, -1.5, 0.0))
        room.triangles = o3d.utility.Vector3iVector(np.asarray(room.triangles)[:, ::-1].copy())
        crate = o3d.geometry.TriangleMesh.create_box(0.5, 0.6, 0.8)
        crate.translate((1.5, -0.3, 0.0))
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(room + crate))

    def render(self, T_world_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        K = np.array([[INTR.fx, 0, INTR.cx], [0, INTR.fy, INTR.cy], [0, 0, 1]])
        rays = self.scene.create_rays_pinhole(
            o3d.core.Tensor(K), o3d.core.Tensor(inv_T(T_world_camera)), INTR.width, INTR.height
        )
        t_hit = self.scene.cast_rays(rays)["t_hit"].numpy()
        r = rays.numpy()
        d_cam = r[..., 3:] @ inv_T(T_world_camera)[:3, :3].T
        depth = (t_hit * d_cam[..., 2]).astype(np.float32)
        hit = np.isfinite(depth)
        depth[~hit] = 0.0
        p = r[..., :3] + np.where(hit, t_hit, 0.0)[..., None] * r[..., 3:]
        g = 0.5 + 0.5 * np.sin(p * np.array([9.0, 7.0, 11.0]) + p[..., [1, 2, 0]] * 4.0)
        return (g * 255).astype(np.uint8), depth


@pytest.fixture(scope="module")
def scene_and_map() -> tuple[BoxScene, PointMap]:
    sc = BoxScene()
    m = PointMap(voxel_m=0.02)
    for x in (0.0, 0.8):
        for yaw in np.linspace(-math.pi, math.pi, 7)[:-1]:
            T = camera_from_body(body_pose(x, 0.2, 1.2, yaw, 0.15))
            rgb, d = sc.render(T)
            m.integrate(rgb, d, INTR, T)
    return sc, m


def test_render_matches_ray_cast_truth(scene_and_map: tuple[BoxScene, PointMap]) -> None:
    sc, m = scene_and_map
    T = camera_from_body(body_pose(0.4, -0.3, 1.0, 0.4, 0.1))  # a pose no keyframe had
    rgb_t, d_t = sc.render(T)
    v = render(m, T, INTR)
    both = (v.depth_m > 0) & (d_t > 0)
    err = np.abs(v.depth_m - d_t)[both]
    # coverage of the true image (the floor behind the crate was never seen by a keyframe: ~7 %)
    assert both.sum() / (d_t > 0).sum() > 0.9
    assert np.median(err) < 0.004
    assert np.mean(err > 0.05) < 0.02
    assert abs(v.valid_ratio - (v.depth_m > 0).mean()) < 1e-9
    col_err = np.abs(v.color.astype(int) - rgb_t.astype(int))[both]
    assert np.median(col_err) < 12
    # point ids: the surfel behind each pixel lies on that pixel's ray, near the rendered depth
    vv, uu = np.nonzero(v.point_ids >= 0)
    pick = np.random.default_rng(0).choice(vv.size, 500, replace=False)
    P = m.points[v.point_ids[vv[pick], uu[pick]]]
    uv, z = predict.project(P, T, INTR)
    assert np.median(np.hypot(uv[:, 0] - uu[pick], uv[:, 1] - vv[pick])) < 2.0
    assert np.median(np.abs(z - v.depth_m[vv[pick], uu[pick]])) < 0.01


def test_occlusion_independent_of_point_order() -> None:
    rng = np.random.default_rng(1)
    near = np.c_[rng.uniform(-0.3, 0.3, (3000, 2)), np.full(3000, 2.0)]
    far = np.c_[rng.uniform(-3.5, 3.5, (60000, 2)), np.full(60000, 4.0)]
    nrm = np.tile([0.0, 0.0, -1.0], (63000, 1))
    col = np.r_[np.tile([255, 0, 0], (3000, 1)), np.tile([0, 0, 255], (60000, 1))]
    pts = np.r_[near, far]
    a = render(PointMap.from_arrays(pts, col, nrm, np.full(63000, 0.04)), np.eye(4), INTR)
    order = rng.permutation(63000)
    b = render(PointMap.from_arrays(pts[order], col[order], nrm[order], np.full(63000, 0.04)), np.eye(4), INTR)
    np.testing.assert_array_equal(a.depth_m, b.depth_m)
    c = a.color[110:130, 150:170].reshape(-1, 3)  # centre: the near square
    assert (c[:, 0] == 255).all() and (a.depth_m[110:130, 150:170] == pytest.approx(2.0, abs=1e-3))
    assert (a.color[10:30, 10:30, 2] == 255).all()  # corner: only the far plane


def test_lift_recovers_scene_points(scene_and_map: tuple[BoxScene, PointMap]) -> None:
    sc, m = scene_and_map
    T = camera_from_body(body_pose(0.2, 0.1, 1.1, -0.7, 0.05))
    _, d_t = sc.render(T)
    v = render(m, T, INTR)
    rng = np.random.default_rng(2)
    uv = np.c_[rng.uniform(20, 300, 200), rng.uniform(20, 220, 200)]
    P, ok = lift(v, INTR, uv)
    ui, vi = np.rint(uv).astype(int).T
    z_t = d_t[vi, ui]
    Tcw = inv_T(T)
    z = (P @ Tcw[:3, :3].T + Tcw[:3, 3])[:, 2]
    good = ok & (z_t > 0)
    assert good.mean() > 0.95
    assert np.median(np.abs(z[good] - z_t[good])) < 0.005


def test_feature_tracks_closed_form() -> None:
    # pure rotation about the camera's vertical axis: a point at angle θ moves to tan(θ - ψ)
    T0 = camera_from_body(body_pose(0, 0, 1.0, 0.0))
    bodies = predict.rover_motion(body_pose(0, 0, 1.0, 0.0), rotation_rad=0.3, steps=6)
    cams = predict.camera_path(bodies)
    np.testing.assert_allclose(cams[0], T0, atol=1e-12)
    th = np.array([-0.2, 0.0, 0.25])
    P = np.c_[3.0 * np.cos(th), 3.0 * np.sin(th), np.full(3, 1.0)]
    tr = predict.feature_tracks(P, cams, INTR)
    psi = np.linspace(0, 0.3, 7)
    expect_u = INTR.cx - INTR.fx * np.tan(th[None, :] - psi[:, None])
    np.testing.assert_allclose(tr.uv[..., 0], expect_u, atol=1e-6)
    np.testing.assert_allclose(tr.uv[..., 1], INTR.cy, atol=1e-6)
    assert tr.visible.all()
    # driving forward 1 m towards a point straight ahead keeps it at the centre, depth shrinks by 1 m
    cams = predict.camera_path(predict.rover_motion(body_pose(0, 0, 1.0, 0.0), distance_m=1.0, steps=4))
    tr = predict.feature_tracks([[3.0, 0.0, 1.0]], cams, INTR)
    np.testing.assert_allclose(tr.depth_m[:, 0], [3.0, 2.75, 2.5, 2.25, 2.0])


def test_feature_tracks_occlusion(scene_and_map: tuple[BoxScene, PointMap]) -> None:
    _, m = scene_and_map
    T = camera_from_body(body_pose(0.0, 0.0, 0.5, 0.0))  # looking at the crate (x 1.5..2.0)
    views = render_batch(m, [T], INTR)
    tr = predict.feature_tracks([[2.9, 0.0, 0.4], [1.5, 0.0, 0.4]], [T], INTR, views=views)
    assert not tr.visible[0, 0]  # wall behind the crate is hidden
    assert tr.visible[0, 1]  # crate face is seen


def test_drone_motion_locomotion_model() -> None:
    start = body_pose(1.0, 2.0, 1.0, math.pi / 2)
    t, poses = predict.drone_motion(start, "forward", 1.0)
    np.testing.assert_allclose(poses[-1][:3, 3], [1.0, 3.0, 1.0], atol=1e-9)  # forward = +y at yaw 90°
    pitch = -np.arcsin(np.clip(poses[:, 2, 0], -1, 1))  # pitch of R = Rz Ry Rx
    assert pitch[: len(t) // 4].max() > 0.02  # nose down while accelerating
    assert pitch[-len(t) // 4 :].min() < -0.02  # nose up while braking
    _, rot = predict.drone_motion(start, "cw", math.pi / 2)
    np.testing.assert_allclose(rot[-1][:3, :3], rot_z(0.0), atol=1e-9)


def test_bad_input_named() -> None:
    m = PointMap()
    with pytest.raises(ValueError, match="orthonormal"):
        render(m, make_T(np.zeros((3, 3)), (0, 0, 0)), INTR)
    with pytest.raises(ValueError, match="focal"):
        render(m, np.eye(4), intrinsics(320, 240, -1.0, 262.5, 160, 120))
    with pytest.raises(ValueError, match="intrinsics say 320x240"):
        m.integrate(np.zeros((240, 320, 3), np.uint8), np.zeros((120, 160), np.float32), INTR, np.eye(4))
    with pytest.raises(ValueError, match="float metres"):
        m.integrate(np.zeros((240, 320, 3), np.uint8), np.zeros((240, 320), np.uint16), INTR, np.eye(4))
    assert render(m, np.eye(4), INTR).valid_ratio == 0.0


def test_integration_is_deterministic_and_ids_stable(scene_and_map: tuple[BoxScene, PointMap]) -> None:
    sc, m = scene_and_map
    T = camera_from_body(body_pose(0.0, 0.2, 1.2, 0.0, 0.15))
    rgb, d = sc.render(T)
    a = PointMap(voxel_m=0.02)
    b = PointMap(voxel_m=0.02)
    for mm in (a, b):
        mm.integrate(rgb, d, INTR, T)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.ids, np.arange(len(a)))
    before = a.points.copy()
    added = a.integrate(rgb, d, INTR, T)  # the same frame again associates with the surfels it drew
    assert added < 0.01 * len(a) and a.version == 2
    assert np.abs(a.points[: len(before)] - before).max() < 0.02  # they slide within the surface only


def _assert_same_picture(a: View, b: View) -> None:
    np.testing.assert_array_equal(a.point_ids, b.point_ids)
    np.testing.assert_array_equal(a.depth_m, b.depth_m)
    np.testing.assert_array_equal(a.color, b.color)


def _clutter_map(seed: int) -> PointMap:
    """A seeded 6 x 4 x 3 m room of noisy, two-layer walls and random crates, surfels of random size
    and tilt, rows in 25 cm cells (as ``integrate`` orders them, so culling blocks are compact)."""
    rng = np.random.default_rng(seed)
    parts = []
    for axis, level, normal_sign in ((0, -1.0, 1), (0, 5.0, -1), (1, -2.0, 1), (1, 2.0, -1), (2, 0.0, 1), (2, 3.0, -1)):
        for layer in (0.0, 0.008):  # a noisy surface is fused into ~2 layers of surfels
            p = rng.uniform((-1.0, -2.0, 0.0), (5.0, 2.0, 3.0), (30000, 3))
            p[:, axis] = level - normal_sign * layer + rng.normal(0.0, 0.002, 30000)
            n = np.zeros((30000, 3))
            n[:, axis] = normal_sign
            parts.append((p, n))
    for _ in range(12):  # crates: faces towards +x / -y / +z
        c, s = rng.uniform((0.0, -1.5, 0.0), (4.5, 1.5, 1.5)), rng.uniform(0.2, 0.8, 3)
        for axis in range(3):
            p = c + rng.uniform(-s / 2, s / 2, (3000, 3))
            p[:, axis] = c[axis] + s[axis] / 2
            n = np.zeros((3000, 3))
            n[:, axis] = 1.0
            parts.append((p, n))
    pts = np.concatenate([p for p, _ in parts])
    nrm = np.concatenate([n for _, n in parts]) + rng.normal(0.0, 0.2, (len(pts), 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    cell = np.floor(pts / 0.25).astype(np.int64)
    order = np.lexsort((cell[:, 2], cell[:, 1], cell[:, 0]))
    col = rng.integers(0, 256, (len(pts), 3))
    rad = rng.uniform(0.004, 0.05, len(pts))
    return PointMap.from_arrays(pts[order], col[order], nrm[order], rad[order], voxel_m=0.01)


@pytest.mark.parametrize("seed", [0, 1])
def test_culling_changes_no_pixel(seed: int) -> None:
    """Frustum and occlusion culling skip only what could not win a pixel: the picture equals the
    brute-force render (every surfel, whole image) pixel for pixel, ids, depth and colour, from poses
    inside the clutter, close to it (blocks cut by the near plane) and behind crates."""
    m = _clutter_map(seed)
    rng = np.random.default_rng(100 + seed)
    culled = drawn = drawn_brute = 0
    for _ in range(6):
        x, y, z = rng.uniform((0.0, -1.5, 0.2), (4.5, 1.5, 2.0))
        T = camera_from_body(body_pose(x, y, z, rng.uniform(-math.pi, math.pi), rng.uniform(-0.4, 0.4)))
        b = render(m, T, INTR, cull=False)
        assert b.valid_ratio > 0.5
        for threads in (1, 2):
            a = render(m, T, INTR, threads=threads)
            _assert_same_picture(a, b)
            culled += a.stats["blocks_culled"] + a.stats["surfels_culled"]
        drawn += a.stats["surfels_drawn"]
        drawn_brute += b.stats["surfels_drawn"]
    assert culled > 0 and drawn < drawn_brute  # culling did skip something (else this test would prove nothing)


def test_thread_count_changes_no_pixel(scene_and_map: tuple[BoxScene, PointMap]) -> None:
    """Threads own interleaved bands of rows and draw in the same order: the same picture on 1 or 2."""
    _, m = scene_and_map
    for T in (camera_from_body(body_pose(0.4, -0.3, 1.0, 0.4, 0.1)), camera_from_body(body_pose(0.0, 0.0, 0.5, 0.0))):
        one = render(m, T, INTR, threads=1)
        _assert_same_picture(one, render(m, T, INTR, threads=2))
        _assert_same_picture(one, render(m, T, INTR, threads=1, cull=False))
    with pytest.raises(ValueError, match="threads"):
        render(m, np.eye(4), INTR, threads=0)


def test_hole_fill_closes_gaps_not_silhouettes() -> None:
    """A plane of surfels that do not quite touch: the fill closes the cracks between them (plane
    depth re-intersected there) and grows nothing beyond the plane's outline."""
    g = np.arange(-0.5, 0.5, 0.02)
    xy = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    n = len(xy)
    pts = np.c_[xy, np.full(n, 2.0)]
    m = PointMap.from_arrays(pts, np.full((n, 3), 200), np.tile([0.0, 0.0, -1.0], (n, 1)), np.full(n, 0.008))
    bare = render(m, np.eye(4), INTR, hole_fill=0)
    filled = render(m, np.eye(4), INTR, hole_fill=2)
    inner = (slice(70, 170), slice(100, 220))  # inside the plane's image (rows 53-183, columns 93-223)
    assert (bare.depth_m[inner] > 0).mean() < 0.7  # cracks between the surfels ...
    assert (filled.depth_m[inner] > 0).all()  # ... all closed, at the plane's depth
    np.testing.assert_allclose(filled.depth_m[inner], 2.0, atol=1e-3)
    ys, xs = np.nonzero(bare.depth_m > 0)
    grown = filled.depth_m > 0
    grown[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1] = False
    assert not grown.any()  # nothing beyond the outline the surfels drew
    assert (filled.color[filled.depth_m > 0] == 200).all()
