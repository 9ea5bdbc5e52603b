"""The truth world: exact depth against closed forms, bodies in view, the poster's visibility,
and scene-file errors that name the file and the field."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from resight.geometry import body_pose, camera_from_body, intrinsics
from resight_sim import bodies
from resight_sim.lockstep import SimConfig, Simulation, drone_intrinsics
from resight_sim.scene import SceneError, default_scene_path, load_scene
from resight_sim.world import World


def test_cast_rays_closed_form(world: World) -> None:
    (x0, y0, _), (x1, y1, z1) = world.bounds_m
    o = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, -0.5, 2.5]])
    d = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
    dist = world.cast_rays(o, d)
    assert dist[0] == pytest.approx(1.0, abs=1e-4)  # floor
    assert dist[1] == pytest.approx(z1 - 1.0, abs=1e-4)  # ceiling
    assert dist[2] == pytest.approx(0.0 - x0, abs=1e-4)  # wall behind the rover, above the furniture


def test_render_depth_is_z_depth(world: World) -> None:
    # looking straight down from 1 m onto the clutter-free strip ahead of the rover: every
    # pixel's z-depth is 1 m, though the rays' lengths differ by up to 30 %
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera z = world -z
    T[:3, 3] = (1.2, 0.0, 1.0)
    intr = intrinsics(64, 48, 40.0, 40.0, 31.5, 23.5)
    rgb, depth = world.render(T, intr, exclude=tuple(world.body_names()))
    assert depth.shape == (48, 64) and rgb.shape == (48, 64, 3)
    assert np.allclose(depth, 1.0, atol=1e-4)
    assert rgb.std() > 5  # textured, not flat colour


def test_bodies_are_visible_and_hidden(world: World) -> None:
    sim = Simulation(SimConfig(seed=2), world=world)
    d = sim.drone("0")
    d.place(1.2, 0.0, 0.0, 0.0)
    sim.step(1e-3)
    rgb, depth, T = sim.rover_rgbd_truth()
    # the drone 1.2 m ahead on the floor: the ray to its centre stops at its back face
    c = sim.rover_intrinsics
    p_cam = np.linalg.inv(T) @ np.append(d.pos, 1.0)
    u, v = c.fx * p_cam[0] / p_cam[2] + c.cx, c.fy * p_cam[1] / p_cam[2] + c.cy
    z = float(depth[int(round(v)), int(round(u))])
    assert z == pytest.approx(p_cam[2] - bodies.DRONE_SIZE_M[0] / 2, abs=0.01)
    world.set_body_pose(d.name, None)
    _, depth2 = world.render(T, c, exclude=(sim.rover.name,))
    assert float(depth2[int(round(v)), int(round(u))]) > z + 0.1  # the floor behind it


def test_poster_hidden_from_rover_start_visible_from_above(world: World) -> None:
    sim = Simulation(SimConfig(seed=0), world=world)
    pts = world.poster.sample_points()
    assert world.poster.text == "DRONE TEST SII 2025"
    assert world.visible_fraction(pts, sim.rover.T_world_camera, sim.rover_intrinsics) == 0.0
    # inside the rover camera's frustum (projected), so it is the cabinet that hides it
    Tcw = np.linalg.inv(sim.rover.T_world_camera)
    pc = pts @ Tcw[:3, :3].T + Tcw[:3, 3]
    assert np.all(pc[:, 2] > 0) and np.all(np.abs(pc[:, 0] / pc[:, 2]) < 0.6)
    # a drone that flew up and over the cabinet sees all of it
    T_drone = camera_from_body(body_pose(4.3, 0.0, 2.1, 0.0), bodies.DRONE_CAMERA_IN_BODY_M)
    intr = drone_intrinsics()
    assert world.visible_fraction(pts, T_drone, intr) == 1.0
    rgb, _ = world.render(T_drone, intr)
    Tcd = np.linalg.inv(T_drone)
    pc = world.poster.corners_m @ Tcd[:3, :3].T + Tcd[:3, 3]
    u = intr.fx * pc[:, 0] / pc[:, 2] + intr.cx
    v = intr.fy * pc[:, 1] / pc[:, 2] + intr.cy
    patch = rgb[int(v.min()) + 12 : int(v.max()) - 12, int(u.min()) + 12 : int(u.max()) - 12].astype(float)
    luma = patch.mean(axis=2)
    assert patch.shape[0] > 100 and patch.shape[1] > 200  # about 0.7 x 1.2 m at 2.2 m
    assert np.mean(luma > 140) > 0.5 and np.mean(luma < 40) > 0.05  # a light poster with black letters


def _scene_with(tmp_path: Path, edit: dict[str, object]) -> Path:
    data = json.loads(default_scene_path().read_text())
    data.update(edit)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(data))
    return p


def test_scene_errors_name_file_and_field(tmp_path: Path) -> None:
    base = json.loads(default_scene_path().read_text())
    objs = base["objects"]
    objs[2] = dict(objs[2], size_m=[1.0, -2.0, 1.0])
    with pytest.raises(SceneError, match=r"bad\.json: objects\[2\]\.size_m: expected 3 positive numbers"):
        load_scene(_scene_with(tmp_path, {"objects": objs}))
    with pytest.raises(SceneError, match=r"bad\.json: room\.walls\.x_min: 'marble' is not one of"):
        load_scene(_scene_with(tmp_path, {"room": dict(base["room"], walls={"x_min": "marble"})}))
    with pytest.raises(SceneError, match=r"bad\.json: poster\.wall: missing"):
        load_scene(_scene_with(tmp_path, {"poster": {"text": "X", "along_m": 0, "height_m": 1, "size_m": [1, 1]}}))
    with pytest.raises(SceneError, match=r"bad\.json: format: expected"):
        load_scene(_scene_with(tmp_path, {"format": "v0"}))
    p = tmp_path / "broken.json"
    p.write_text('{"format": "resight-sim-scene/1",\n "room": {,}}')
    with pytest.raises(SceneError, match=r"broken\.json: invalid JSON at line 2 column"):
        load_scene(p)
    with pytest.raises(SceneError, match=r"missing\.json: cannot read"):
        load_scene(tmp_path / "missing.json")


def test_seed_changes_textures_not_geometry() -> None:
    spec = load_scene(None)
    from dataclasses import replace

    small = replace(spec, texel_m=0.03, clutter=replace(spec.clutter, count=0))
    a, b = World(small, seed=1), World(small, seed=2)
    T = camera_from_body(body_pose(0, 0, 0, 0), bodies.ROVER_CAMERA_IN_BASE_M)
    intr = intrinsics(80, 60, 50.0, 50.0, 39.5, 29.5)
    ra, da = a.render(T, intr)
    rb, db = b.render(T, intr)
    assert np.array_equal(da, db)
    assert not np.array_equal(ra, rb)
    assert math.isclose(float(da[30, 40]), float(World(small, seed=1).render(T, intr)[1][30, 40]))


def test_static_cache_still_sees_moving_bodies(world: World) -> None:
    # the ray caster's cache of the static room's hits (the GL backend has none)
    sim = Simulation(SimConfig(seed=4), world=world)
    T, intr = sim.rover.T_world_camera, sim.rover_intrinsics
    d = sim.drone("0")
    d.place(5.0, 2.5, 1.5, 0.0)  # out of view
    sim.step(1e-3)
    _, before = world.render_raycast(T, intr, exclude=("rover/0",))
    d.place(1.0, 0.0, 0.0, 0.0)  # into view; same camera pose: the room's hits are cached
    sim.step(1e-3)
    rgb, cached = world.render_raycast(T, intr, exclude=("rover/0",))
    world._static_cache.clear()
    rgb2, fresh = world.render_raycast(T, intr, exclude=("rover/0",))
    assert np.array_equal(cached, fresh) and np.array_equal(rgb, rgb2)
    assert np.count_nonzero(np.abs(cached - before) > 0.05) > 200  # the drone appeared


def test_mesh_export_covers_the_room(world: World) -> None:
    m = world.mesh(cell_m=0.25)
    v = np.asarray(m.vertices)
    c = np.asarray(m.vertex_colors)
    (x0, y0, z0), (x1, y1, z1) = world.bounds_m
    assert len(m.triangles) > 1000 and len(c) == len(v)
    assert np.allclose(v.min(axis=0), (x0, y0, z0), atol=1e-6) and np.allclose(v.max(axis=0), (x1, y1, z1), atol=1e-6)
    assert c.std() > 0.05  # textured colours, not one grey
