"""The GL rasteriser draws the ray caster's picture: per view, away from depth edges, >= 99 % of the
pixels have the very same colour and (where both hit) a depth within 1 mm; the same comparison
rejects the picture of a rasteriser that forgot GL's half-pixel convention. Renders from several
threads at once are the sequential ones; no GL context means the ray caster, with one warning."""

from __future__ import annotations

import logging
import math
import multiprocessing
import threading
from dataclasses import replace

import numpy as np
import numpy.typing as npt
import pytest
from resight.geometry import body_pose, camera_from_body, intrinsics, make_T, rot_z
from resight.v1 import common_pb2
from resight_sim import bodies, gl
from resight_sim.lockstep import SimConfig, Simulation, drone_intrinsics, rover_intrinsics
from resight_sim.scene import SceneSpec, load_scene
from resight_sim.world import World

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]


def _rot_x(a: float) -> F64:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _look_at(eye: tuple[float, float, float], target: tuple[float, float, float]) -> F64:
    """T_world_camera of an OpenCV camera at ``eye`` looking at ``target`` (image rows down = world -z)."""
    z = np.subtract(target, eye).astype(np.float64)
    z /= np.linalg.norm(z)
    x = np.cross(z, (0.0, 0.0, 1.0))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], axis=1), eye)


def _edges(depth: F32) -> npt.NDArray[np.bool_]:
    """Pixels next to a depth edge (a jump of more than 2 % to a 4-neighbour, or hit / no hit),
    grown by one pixel: where a pixel centre may fall on either side of a silhouette."""
    d = depth.astype(np.float64)
    e = np.zeros(d.shape, np.bool_)
    for a, b in ((d[:, 1:], d[:, :-1]), (d[1:, :], d[:-1, :])):
        jump = (np.abs(a - b) > 0.02 * np.minimum(a, b)) | ((a > 0) != (b > 0))
        if a.shape[1] != d.shape[1]:
            e[:, 1:] |= jump
            e[:, :-1] |= jump
        else:
            e[1:, :] |= jump
            e[:-1, :] |= jump
    grown = e.copy()
    grown[1:, :] |= e[:-1, :]
    grown[:-1, :] |= e[1:, :]
    grown[:, 1:] |= e[:, :-1]
    grown[:, :-1] |= e[:, 1:]
    return grown


def parity(ref: tuple[U8, F32], got: tuple[U8, F32], mask: npt.NDArray[np.bool_] | None = None) -> tuple[float, float]:
    """(fraction of identical colours, fraction of depths within 1 mm where both hit) over the
    pixels away from the reference's depth edges (and inside ``mask``)."""
    (r0, d0), (r1, d1) = ref, got
    keep = ~_edges(d0) & ~_edges(d1)
    if mask is not None:
        keep &= mask
    same = np.all(r0 == r1, axis=2)[keep]
    both = keep & (d0 > 0) & (d1 > 0)
    close = np.abs(d0 - d1)[both] <= 1e-3
    return float(same.mean()), float(close.mean()) if close.size else 1.0


def _views(world: World) -> list[tuple[str, F64, common_pb2.CameraIntrinsics, tuple[str, ...], dict[str, F64 | None]]]:
    rover = body_pose(0.0, 0.0, 0.0, 0.0)
    T_rover_cam = camera_from_body(rover, bodies.ROVER_CAMERA_IN_BASE_M)
    # a drone hovering 1 m ahead of the rover, tilted (its shade follows its rotation)
    drone = make_T(rot_z(0.6) @ _rot_x(0.25), (0.9, 0.15, 0.45))
    seated = rover @ bodies.T_base_seat()
    T_drone_up = camera_from_body(body_pose(4.3, 0.0, 2.1, 0.0), bodies.DRONE_CAMERA_IN_BODY_M)
    near_wall = _look_at((6.38, -1.0, 1.2), (6.5, -0.6, 1.0))  # 12 cm from the far wall, oblique
    return [
        ("rover camera at the start", T_rover_cam, rover_intrinsics(), ("rover/0",), {"rover/0": rover}),
        (
            "rover and a flying drone",
            _look_at((-0.8, -0.7, 1.0), (0.5, 0.0, 0.3)),
            drone_intrinsics(),
            (),
            {"rover/0": body_pose(0.0, 0.0, 0.0, 0.5), "drone/0": drone},
        ),
        (
            "seated drone's camera",
            camera_from_body(seated, bodies.DRONE_CAMERA_IN_BODY_M),
            drone_intrinsics(),
            ("drone/0",),
            {"rover/0": rover, "drone/0": seated},
        ),
        ("over the cabinet at the poster", T_drone_up, drone_intrinsics(), (), {}),
        ("near a wall", near_wall, rover_intrinsics(), (), {}),
    ]


@pytest.fixture(scope="module")
def gl_world(world: World) -> World:
    assert world.renderer == "gl", "no GL context on this machine (make system-deps installs Mesa's EGL)"
    for name in ("rover/0", "drone/0"):  # the bodies exist (hidden unless a view's poses place them)
        if name not in world.body_names():
            world.set_body_pose(name, None)
    return world


def test_gl_draws_the_ray_casters_picture(gl_world: World) -> None:
    for name, T, intr, exclude, poses in _views(gl_world):
        ref = gl_world.render_raycast(T, intr, exclude, poses)
        got = gl_world.render_gl(T, intr, exclude, poses)
        colour, depth = parity(ref, got)
        print(f"{name}: {100 * colour:.4f} % same colour, {100 * depth:.4f} % depth within 1 mm")
        assert got[0].shape == ref[0].shape and got[1].dtype == np.float32
        assert colour >= 0.99 and depth >= 0.99, name
        assert np.mean(got[1] > 0) > 0.99  # a closed room: (almost) every pixel hits
        if poses.get("drone/0") is not None and "drone/0" not in exclude:
            # the bodies' own pixels (in front of the empty room) on their own: their shade moves with them
            _, empty = gl_world.render_raycast(T, intr, exclude, {})
            on_body = ref[1] < empty - 0.01
            assert on_body.mean() > 0.02, name
            colour_b, depth_b = parity(ref, got, on_body)
            print(f"{name}, bodies only: {100 * colour_b:.4f} % same colour, {100 * depth_b:.4f} % depth")
            assert colour_b >= 0.99 and depth_b >= 0.99


def test_parity_rejects_a_half_pixel_shift(gl_world: World) -> None:
    """A rasteriser that sampled at GL's pixel corners, not the pinhole's centres, draws the
    picture rendered here with the principal point half a pixel off: the test above must fail it."""
    name, T, intr, exclude, poses = _views(gl_world)[0]
    ref = gl_world.render_raycast(T, intr, exclude, poses)
    off = intrinsics(intr.width, intr.height, intr.fx, intr.fy, intr.cx - 0.5, intr.cy - 0.5)
    colour, _ = parity(ref, gl_world.render_gl(T, off, exclude, poses))
    print(f"{name}, principal point half a pixel off: {100 * colour:.2f} % same colour")
    assert colour < 0.9, f"{name}: {colour}"


def test_parity_rejects_bodies_shaded_as_if_unrotated(gl_world: World) -> None:
    """The same comparison on the bodies' pixels fails a rasteriser that kept the bodies' shade of
    their body frame (the uploaded one) instead of following their rotation."""
    name, T, intr, exclude, poses = _views(gl_world)[1]
    ref = gl_world.render_raycast(T, intr, exclude, poses)
    _, empty = gl_world.render_raycast(T, intr, exclude, {})
    assert gl_world._gl is not None
    Tcw = np.linalg.inv(T)
    draws = [
        gl.Draw(n, Tcw @ Tb, gl_world._shade_of(gl_world._bodies[n].normals_body))
        for n, Tb in poses.items()
        if Tb is not None
    ]
    draws.append(gl.Draw("", Tcw))
    rgb, depth = gl_world._gl.render(gl_world._gl_scene_id(), gl.projection(intr), draws, intr.width, intr.height)
    assert depth is not None
    colour, depth_ok = parity(ref, (rgb, depth), ref[1] < empty - 0.01)
    print(f"{name}, bodies only, unrotated shade: {100 * colour:.2f} % same colour")
    assert colour < 0.9 and depth_ok >= 0.99, f"{name}: {colour}"


def test_renders_from_many_threads_are_the_sequential_ones(gl_world: World) -> None:
    views = _views(gl_world)
    expected = [gl_world.render_gl(T, intr, ex, poses) for _, T, intr, ex, poses in views]
    got: dict[int, tuple[U8, F32]] = {}

    def worker(k: int) -> None:
        for _ in range(3):
            _, T, intr, ex, poses = views[k]
            got[k] = gl_world.render_gl(T, intr, ex, poses)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(len(views))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for k, (rgb, depth) in enumerate(expected):
        assert np.array_equal(got[k][0], rgb) and np.array_equal(got[k][1], depth)


def test_nothing_hit_is_black_at_depth_zero(gl_world: World) -> None:
    T = _look_at((9.0, 0.0, 1.0), (12.0, 0.0, 1.0))  # outside the room, looking away from it
    intr = rover_intrinsics()
    gl_world.render_gl(_views(gl_world)[0][1], intr)  # the buffers full of a room first
    for rgb, depth in (gl_world.render_gl(T, intr), gl_world.render_raycast(T, intr)):
        assert not rgb.any() and not depth.any()
    assert not gl_world.render_rgb(T, drone_intrinsics()).any()


def test_colour_only_render_is_the_colour(gl_world: World) -> None:
    _, T, intr, ex, poses = _views(gl_world)[2]
    assert np.array_equal(gl_world.render_rgb(T, intr, ex, poses), gl_world.render_gl(T, intr, ex, poses)[0])


def test_projection_puts_pixel_centres_on_the_pinhole() -> None:
    intr = intrinsics(64, 48, 40.0, 41.0, 31.5, 23.5)
    P = gl.projection(intr)
    for u, v, z in ((0, 0, 1.0), (63, 47, 3.0), (10.25, 30.5, 0.5)):
        pc = np.array([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z, 1.0])
        clip = P @ pc
        ndc = clip[:3] / clip[3]
        # window coordinates: pixel u's centre is at u + 1/2; v = 0 is GL's first (bottom) row
        assert (ndc[0] + 1) / 2 * intr.width == pytest.approx(u + 0.5)
        assert (ndc[1] + 1) / 2 * intr.height == pytest.approx(v + 0.5)
        assert (ndc[2] + 1) / 2 == pytest.approx(1 - gl.NEAR_M / z)


def test_without_gl_the_cameras_fall_back_to_the_ray_caster(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(gl, "_shared", gl._Shared())
    monkeypatch.setenv("GLCONTEXT_LINUX_LIBEGL", "/nonexistent/libEGL.so.1")
    spec = load_scene(None)
    small = replace(spec, texel_m=0.05, clutter=replace(spec.clutter, count=0))
    with caplog.at_level(logging.WARNING, logger="resight_sim.gl"):
        worlds = [World(small, seed=1), World(small, seed=1)]
    assert [w.renderer for w in worlds] == ["raycast", "raycast"]
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "ray caster" in warnings[0].getMessage()
    intr = intrinsics(32, 24, 20.0, 20.0, 15.5, 11.5)
    T = camera_from_body(body_pose(0, 0, 0, 0), bodies.ROVER_CAMERA_IN_BASE_M)
    rgb, depth = worlds[0].render(T, intr)
    ref = worlds[0].render_raycast(T, intr)
    assert np.array_equal(rgb, ref[0]) and np.array_equal(depth, ref[1])
    with pytest.raises(gl.GlUnavailable):
        worlds[0].render_gl(T, intr)


def _renderer_in_child(spec: SceneSpec) -> str:
    return World(spec, 1).renderer


def test_a_process_forked_from_one_with_a_context_uses_the_ray_caster(gl_world: World) -> None:
    spec = load_scene(None)
    small = replace(spec, texel_m=0.05, clutter=replace(spec.clutter, count=0))
    with multiprocessing.get_context("fork").Pool(1) as pool:
        assert pool.apply(_renderer_in_child, (small,)) == "raycast"  # not a hang in the parent's GL state


def test_the_lockstep_simulation_takes_the_setting(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RESIGHT_SIM_RENDERER", "raycast")
    spec = load_scene(None)
    small = replace(spec, texel_m=0.05, clutter=replace(spec.clutter, count=0))
    monkeypatch.setattr(
        "resight_sim.lockstep.World.load", lambda scene, seed, renderer, *changes: World(small, seed, renderer)
    )
    assert Simulation(SimConfig(seed=0)).world.renderer == "raycast"
    assert Simulation(SimConfig(seed=0, renderer="gl")).world.renderer == "gl"
    with pytest.raises(ValueError, match="unknown renderer 'vulkan'"):
        World(small, 0, "vulkan")


def test_video_frames_are_the_pictures_yuv(gl_world: World) -> None:
    """The drone camera's YUV 4:2:0 (what the Tello emulator encodes) is the colour render's, converted
    as FFmpeg's swscale converts (BT.601, limited range), and encodes to H.264 that decodes to it."""
    import av
    from resight_sim.tello.video import H264Encoder

    _, T, intr, exclude, poses = _views(gl_world)[1]
    rgb = gl_world.render_rgb(T, intr, exclude, poses)
    yuv = gl_world.render_i420(T, intr, exclude, poses)
    h, w = rgb.shape[:2]
    assert yuv.shape == (h * 3 // 2, w)
    d = np.abs(yuv.astype(int) - gl.i420_of(rgb))
    assert d.max() <= 1 and np.mean(d > 0) < 1e-4  # float32 rounding in the shader vs numpy
    ref = np.asarray(av.VideoFrame.from_ndarray(rgb, format="rgb24").reformat(format="yuv420p").to_ndarray())
    dy, duv = np.abs(yuv[:h].astype(int) - ref[:h]), np.abs(yuv[h:].astype(int) - ref[h:])
    assert np.mean(dy <= 1) == 1.0 and duv.mean() < 1.0  # chroma: a 2 x 2 mean, swscale filters
    ray = gl_world.render_raycast(T, intr, exclude, poses)[0]
    assert np.array_equal(gl_world._render_i420_raycast(T, intr, exclude, poses), gl.i420_of(ray))
    enc, dec = H264Encoder(), av.CodecContext.create("h264", "r")
    frames = []
    for _ in range(3):
        for pkt in dec.parse(enc.encode(yuv)):
            frames += [f.to_ndarray(format="rgb24") for f in dec.decode(pkt)]
    assert frames and np.abs(frames[-1].astype(int) - rgb).mean() < 6


def _full_draw(
    world: World, T: F64, intr: common_pb2.CameraIntrinsics, ex: tuple[str, ...], poses: dict[str, F64 | None]
) -> tuple[U8, F32]:
    """The frame drawn in full, the bodies then the room (what a moving camera gets): past the room cache."""
    renderer = world._gl
    assert renderer is not None

    def full(sid: int, P: F64, draws: list[gl.Draw], w: int, h: int, mode: str = "rgbd") -> tuple[U8, F32 | None]:
        return renderer._call(lambda c: c._draw(c.scenes[sid], P, draws, w, h, mode))

    real = renderer.render
    renderer.render = full  # type: ignore[method-assign]
    try:
        return world.render_gl(T, intr, ex, poses)
    finally:
        renderer.render = real  # type: ignore[method-assign]


def test_a_camera_standing_still_draws_the_room_once_and_the_same_frames(gl_world: World) -> None:
    """The parked rover's camera keeps the room's picture and draws only the bodies over it: every frame is
    the full draw's, bit for bit, while the drone flies through the view — in front of the room, partly
    hidden behind the furniture, half out of the picture, at the camera's lens (the whole window), out of
    sight and gone; and a camera that moves draws in full again."""
    rover = body_pose(0.0, 0.0, 0.0, 0.0)
    T = camera_from_body(rover, bodies.ROVER_CAMERA_IN_BASE_M)
    intr = rover_intrinsics()
    cam = T[:3, 3]
    rng = np.random.default_rng(12)
    drones: list[F64 | None] = [
        make_T(rot_z(0.3), (1.2, 0.0, 0.4)),  # ahead, in front of the room
        make_T(rot_z(-0.8) @ _rot_x(0.2), (2.6, 0.4, 0.3)),  # further, near the furniture
        make_T(np.eye(3), (1.0, 0.55, 0.35)),  # at the picture's edge
        make_T(np.eye(3), (cam[0] + 0.05, cam[1], cam[2])),  # in the lens: reaches the near plane
        make_T(np.eye(3), (-1.5, 0.0, 0.5)),  # behind the camera: out of sight
        None,  # gone (hidden)
    ]
    for _ in range(6):  # and random poses in the view
        x, y, z = rng.uniform(0.5, 4.0), rng.uniform(-1.2, 1.2), rng.uniform(0.05, 1.5)
        drones.append(make_T(rot_z(rng.uniform(-3, 3)) @ _rot_x(rng.uniform(-0.3, 0.3)), (x, y, z)))
    g = gl_world._gl
    assert g is not None
    frames = 0
    for Td in drones:
        poses: dict[str, F64 | None] = {"rover/0": rover, "drone/0": Td}
        want = _full_draw(gl_world, T, intr, ("rover/0",), poses)
        for _ in range(2):  # the first frame of a view may be drawn in full; the second is the room's
            got = gl_world.render_gl(T, intr, ("rover/0",), poses)
            assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
            frames += 1
    seen = g._call(lambda gl_: [r.key for r in gl_.rooms.values()])
    assert len(seen) >= 1  # the still camera's room was kept
    assert frames == 2 * len(drones)
    # the drone was in the picture in some of the frames (else the test shows nothing)
    visible = [
        Td
        for Td in drones
        if Td is not None and _full_draw(gl_world, T, intr, ("rover/0",), {"rover/0": rover, "drone/0": Td})[1].any()
    ]
    assert len(visible) >= 6
    moved = _look_at((0.2, 0.1, 0.5), (3.0, 0.5, 0.4))
    poses = {"rover/0": rover, "drone/0": drones[0]}
    got = gl_world.render_gl(moved, intr, ("rover/0",), poses)
    want = _full_draw(gl_world, moved, intr, ("rover/0",), poses)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


def test_screen_rect_holds_what_a_box_draws() -> None:
    intr = rover_intrinsics()
    P = gl.projection(intr)
    lo, hi = np.array([-0.1, -0.1, -0.1], np.float32), np.array([0.1, 0.1, 0.1], np.float32)
    M = make_T(np.eye(3), (0.0, 0.0, 2.0))  # 2 m ahead on the axis: fx * 0.1 / 1.9 px either side of cx
    x, y, w, h = gl.screen_rect([((lo, hi), M)], P, intr.width, intr.height) or (0, 0, 0, 0)
    half = intr.fx * 0.1 / 1.9
    assert x == math.floor(intr.cx + 0.5 - half) - 1 and x + w == math.ceil(intr.cx + 0.5 + half) + 1
    assert y == math.floor(intr.cy + 0.5 - intr.fy * 0.1 / 1.9) - 1
    assert gl.screen_rect([((lo, hi), make_T(np.eye(3), (0.0, 0.0, 0.05)))], P, 640, 480) == (0, 0, 640, 480)
    assert gl.screen_rect([((lo, hi), make_T(np.eye(3), (50.0, 0.0, 2.0)))], P, 640, 480) is None
