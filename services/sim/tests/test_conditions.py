"""The harder world (issue 13, items 2 and 3): each condition changes what it claims, seeded."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError
from resight import vehicles
from resight_sim import conditions
from resight_sim.conditions import Conditions
from resight_sim.drone import DroneModel
from resight_sim.lockstep import SimConfig, Simulation
from resight_sim.settings import SimSettings

DT = 1 / 60


def _sim(seed: int = 4, **strengths: str) -> Simulation:
    return Simulation(SimConfig(seed=seed, conditions=Conditions.of(**strengths)))


def _hover(sim: Simulation, x: float, y: float, belly_z: float) -> DroneModel:
    """Drone 0 flying, still, at (x, y) with its belly at belly_z (no take-off manoeuvre)."""
    d = sim.drone("0")
    d.place(x, y, belly_z, 0.0)
    d.flying = d.motors_on = True
    d.last_cmd_s = sim.t_s
    sim.step(DT)
    return d


def test_settings_name_a_bad_strength() -> None:
    with pytest.raises(ValidationError, match="gusts"):
        SimSettings(gusts="stronger")
    with pytest.raises(ValueError, match="unknown condition 'wind'"):
        Conditions.of(wind="nominal")
    s = SimSettings(lighting="harder", furniture="nominal", world_change_s=3.0)
    c = s.conditions()
    assert (c.lighting, c.furniture, c.hover_drift, c.change_at_s) == ("harder", "nominal", "off", 3.0)


def test_lamp_off_darkens_where_it_lit_and_tints_the_room() -> None:
    plain = _sim()
    lit = _sim(lighting="nominal")
    T = plain.rover.T_world_camera
    rgb0 = plain.world.render(T, plain.rover_intrinsics, exclude=(plain.rover.name,))[0].astype(np.float64)
    before = lit.world.render(T, lit.rover_intrinsics, exclude=(lit.rover.name,))[0].astype(np.float64)
    lit.step(0.3)  # past change_at_s (0.25 s): the lamp is off
    assert lit.world.changed
    after = lit.world.render(T, lit.rover_intrinsics, exclude=(lit.rover.name,))[0].astype(np.float64)
    y0, yb, ya = (im.mean(axis=2) for im in (rgb0, before, after))
    lamp = (y0 > 30) & (yb > 1.2 * y0) & (yb < 250)  # where the lamp lit the mapping (a fifth more light)
    assert lamp.mean() > 0.05  # the lamp lights a good part of the rover's view
    spec = conditions.LIGHTING["nominal"]
    assert spec is not None
    # where it lit: at least the lamp's share darker, then the room's dimming on top
    assert ya[lamp].mean() < 0.8 * yb[lamp].mean()
    assert ya[lamp].mean() == pytest.approx(spec.brightness * y0[lamp].mean() * 1.0, rel=0.06)
    # the colour shift: blue over red falls by the tint's ratio (0.90 / 1.05)
    ok = (y0 > 30) & (rgb0.max(axis=2) < 240)
    ratio0 = rgb0[ok, 2].sum() / rgb0[ok, 0].sum()
    ratio1 = after[ok, 2].sum() / after[ok, 0].sum()
    assert ratio1 / ratio0 == pytest.approx(spec.tint_rgb[2] / spec.tint_rgb[0], rel=0.03)


def test_moved_objects_are_where_the_seed_put_them() -> None:
    sim = _sim(seed=4, furniture="nominal")
    w = sim.world
    ch = w.prop_changes
    spec = conditions.FURNITURE["nominal"]
    assert spec is not None
    assert sum(v is None for v in ch.values()) == spec.removed
    assert sum(v is not None for v in ch.values()) == spec.moved
    assert _sim(seed=4, furniture="nominal").world.prop_changes == ch  # seeded
    assert _sim(seed=5, furniture="nominal").world.prop_changes != ch
    placed = {o.name: o for o in w._placed}
    down = np.array([[0.0, 0.0, -1.0]])
    top_before = {}
    for name in ch:
        o = placed[name]
        assert max(o.size_m[:2]) <= spec.max_size_m
        x, y = o.center_m
        assert abs(math.atan2(y, x)) < conditions.MOVABLE_HALF_ANGLE_RAD  # in the rover's view at its start
        top_before[name] = 3.0 - float(w.cast_rays([[x, y, 3.0 - 1e-3]], down)[0])
        assert top_before[name] == pytest.approx(o.z_m + o.size_m[2], abs=0.01)  # it is there while mapping
    sim.step(0.3)
    assert w.changed
    poses = w.body_poses()
    for name, c in ch.items():
        o = placed[name]
        x, y = o.center_m
        if c is None:
            assert poses[f"prop/{name}"] is None
            z = 3.0 - float(w.cast_rays([[x, y, 3.0 - 1e-3]], down)[0])
            assert z < top_before[name] - 0.05  # gone: the ray goes on down (to the floor, or what was under it)
            continue
        dx, dy, dyaw = c
        T = poses[f"prop/{name}"]
        assert T is not None
        np.testing.assert_allclose(T[:2, 3], (x + dx, y + dy), atol=1e-9)
        assert math.atan2(T[1, 0], T[0, 0]) == pytest.approx(dyaw, abs=1e-9)
        assert 0.15 <= math.hypot(dx, dy) <= 0.4
        z_new = 3.0 - float(w.cast_rays([[x + dx, y + dy, 3.0 - 1e-3]], down)[0])
        assert z_new == pytest.approx(o.z_m + o.size_m[2], abs=0.01)  # its top, at the new place
    # and the rover's camera sees the difference (the map is stale there)
    sim2 = _sim(seed=4, furniture="nominal")
    T = sim.rover.T_world_camera
    a = sim2.world.render(T, sim.rover_intrinsics, exclude=(sim.rover.name,))[1]
    b = w.render(T, sim.rover_intrinsics, exclude=(sim.rover.name,))[1]
    assert np.mean(np.abs(a - b) > 0.05) > 0.003


def test_hover_drift_grows_over_low_texture_and_with_height() -> None:
    sim = _sim(hover_drift="nominal")
    w = sim.world
    mat_x, mat_y = 1.15, 0.0  # the plain mat (conditions.LOW_TEXTURE_MAT_M)
    tile_x, tile_y = 1.15, -1.2
    assert w.floor_contrast(mat_x, mat_y) < 2.0 < 15.0 < w.floor_contrast(tile_x, tile_y)
    spec = conditions.HOVER_DRIFT["nominal"]
    assert spec is not None

    def rms_speed(x: float, y: float, z: float) -> tuple[float, float]:
        d = _hover(sim, x, y, z)
        vs = []
        for _ in range(int(28 / DT)):
            d.last_cmd_s = sim.t_s  # no auto-land
            sim.step(DT)
            vs.append(d._drift_v[:2].copy())
        v = np.asarray(vs)[int(3 / DT) :]  # past the time constant
        return float(np.sqrt(np.mean(np.sum(v * v, axis=1)) / 2)), d.drift_sd_now_mps

    tiles, sd_tiles = rms_speed(tile_x, tile_y, 0.6)
    mat, sd_mat = rms_speed(mat_x, mat_y, 0.6)
    high, sd_high = rms_speed(tile_x, tile_y, 2.2)
    assert sd_tiles == pytest.approx(spec.sd_mps * (1 + spec.per_m * 0.6), rel=0.03)
    assert sd_mat / sd_tiles == pytest.approx(1 + spec.low_texture_gain * 0.9, rel=0.1)
    assert sd_high / sd_tiles == pytest.approx((1 + spec.per_m * 2.2) / (1 + spec.per_m * 0.6), rel=0.03)
    # the drift itself follows (a seeded 5 s sample of the OU velocity: within a factor)
    assert mat > 2.0 * tiles
    assert high > 1.2 * tiles
    assert 0.5 * sd_tiles < tiles < 1.6 * sd_tiles


def test_a_condition_draws_from_its_own_stream() -> None:
    a, b = _sim(seed=2, gusts="nominal"), _sim(seed=2)
    da, db = _hover(a, 1.2, -1.2, 1.0), _hover(b, 1.2, -1.2, 1.0)
    calm = 0
    while da._gust is None:
        np.testing.assert_array_equal(da.T_world_body, db.T_world_body)  # the same drone until the first gust
        a.step(DT)
        b.step(DT)
        calm += 1
    assert calm > 10


def test_ground_effect_pushes_off_the_deck_edge_cushions_and_drops() -> None:
    sim = _sim(ground_effect="nominal")
    T_deck = sim.rover.T_world_base @ vehicles.T_base_deck()
    c = T_deck[:3, 3]
    half = vehicles.DECK_SIZE_M / 2
    belly = vehicles.DECK_TOP_M + 0.04
    d = _hover(sim, c[0], c[1], belly)
    assert np.linalg.norm(d.ground_push()) < 0.02  # over the middle: the rotors' lifts cancel
    d = _hover(sim, c[0], c[1] + half, belly)  # centred on the deck's left edge
    push = d.ground_push()
    assert push[1] > 0.1 and abs(push[0]) < 0.05 * push[1]  # outwards, off the deck
    d = _hover(sim, c[0], c[1] + 1.0, belly)  # over the floor, far below: nothing
    assert np.linalg.norm(d.ground_push()) < 1e-3
    # landing from 30 cm over the deck: the ground cushions the last centimetres, then the motors cut
    plain = _sim()
    spec = conditions.GROUND_EFFECT["nominal"]
    assert spec is not None

    def land(s: Simulation) -> list[tuple[float, float]]:
        dr = _hover(s, c[0], c[1], vehicles.DECK_TOP_M + 0.30)
        seen: list[tuple[float, float]] = []  # (distance to the deck, descent speed) each step
        z = [dr.pos[2]]

        def watch(s: Simulation) -> None:
            if dr.flying:
                seen.append((dr.tof_hit()[0], (z[-1] - dr.pos[2]) / DT))
            z.append(dr.pos[2])

        assert s.drone_run("0", "land", dt_s=DT, on_step=watch) == "ok"
        assert dr.seated_on == s.rover.name
        return seen

    ge, flat = land(sim), land(plain)
    speed = s_plain = plain.drone("0").p.land_speed_mps
    near = [v for h, v in ge if 0.04 < h < 0.06]
    assert near and float(np.mean(near)) < 0.96 * speed  # cushioned (Cheeseman & Bennett: ~+1.5 % lift, × 4)
    assert all(v == pytest.approx(s_plain, abs=0.01) for h, v in flat[1:] if h > 0.01)  # (hover drift aside)
    # the last height seen in flight: the firmware's cut, not the deck
    assert spec.cut_m - 0.4 / 60 - 1e-3 < ge[-1][0] <= spec.cut_m + 1e-3
    assert flat[-1][0] < 0.4 / 60 + 1e-3


def test_battery_sags_on_a_climb() -> None:
    a, b = _sim(battery_sag="nominal"), _sim()
    for s in (a, b):
        s.drone_run("0", "takeoff")
    da, db = a.drone("0"), b.drone("0")
    assert da.battery_reported_pct < da.battery_pct  # the take-off climb: still sagging
    drained_a0, drained_b0 = da.battery_pct, db.battery_pct
    sags = []

    def watch(s: Simulation) -> None:
        sags.append(s.drone("0").battery_pct - s.drone("0").battery_reported_pct)

    a.drone_run("0", "up 100", on_step=watch)
    b.drone_run("0", "up 100")
    spec = conditions.BATTERY_SAG["nominal"]
    assert spec is not None
    assert max(sags) > 0.35 * spec.sag_pct_per_mps * 1.0  # the climb at up to 1 m/s, lagged
    assert (drained_a0 - da.battery_pct) > 1.3 * (drained_b0 - db.battery_pct)  # drains faster
    assert a.truth()["drone/0"][2, 3] < b.truth()["drone/0"][2, 3] - 0.02  # the climb falls short
    for _ in range(int(6 / DT)):
        a.step(DT)
    assert da.battery_pct - da.battery_reported_pct < 0.2  # recovered in the hover


def test_gusts_push_the_hovering_drone() -> None:
    a, b = _sim(seed=7, gusts="harder"), _sim(seed=7)
    spec = conditions.GUSTS["harder"]
    assert spec is not None
    da, db = _hover(a, 1.2, -1.2, 1.0), _hover(b, 1.2, -1.2, 1.0)
    pushed = np.zeros(3)
    peak = 0.0
    for _ in range(int(14 / DT)):
        for s in (a, b):
            s.step(DT)
        v = da.gust_speed_mps()
        pushed += v * DT
        peak = max(peak, float(np.linalg.norm(v)))
        assert not np.any(db.gust_speed_mps())
    assert 0.45 * spec.peak_mps < peak <= spec.peak_mps
    # the same drone but for the gusts (their own stream): the difference is what the gusts pushed
    np.testing.assert_allclose(da.pos[:2] - db.pos[:2], pushed[:2], atol=0.01)
    assert np.linalg.norm(pushed[:2]) > 0.1
