"""Precision / recall of :class:`~resight_tracker.detect.DroneDetector` on simulated rover frames and
the eq. 5 position error against the simulator's truth (``python -m resight_evals.detection``).

The rover stands still; the detector learns its background with the drone seated on the deck (out of
the rover camera's view). The drone is then put at known positions in front of the rover (distance
along the camera's axis, lateral offset, height) and nudged a few centimetres per frame (a hovering
drone is never still), and, for the negatives, out of the view (back on the floor behind the rover).
A detection is a true positive when its position is within ``tp_radius_m`` of the truth.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from resight_tracker.detect import DroneDetector

F64 = npt.NDArray[np.float64]


@dataclass
class DetectStats:
    positives: int = 0
    true_pos: int = 0
    false_pos: int = 0  # detections far from the drone (with or without the drone in view)
    negatives: int = 0
    neg_detections: int = 0
    errors_m: list[float] = field(default_factory=list)
    depth_errors_m: list[float] = field(default_factory=list)  # along the optical axis, signed
    surface_gap_m: list[float] = field(default_factory=list)  # true centre depth − smallest depth
    out_of_view: int = 0  # spots whose centre is outside the image (negatives when wholly outside)
    by_distance: dict[float, list[int]] = field(default_factory=dict)  # distance → [frames, hits]

    def summary(self) -> dict[str, Any]:
        det = self.true_pos + self.false_pos
        e = np.asarray(self.errors_m)
        dz = np.asarray(self.depth_errors_m)
        return {
            "positive_frames": self.positives,
            "negative_frames": self.negatives,
            "recall": round(self.true_pos / max(1, self.positives), 3),
            "precision": round(self.true_pos / max(1, det), 3),
            "false_positive_rate_no_drone": round(self.neg_detections / max(1, self.negatives), 3),
            "position_error_m": {
                "p50": round(float(np.median(e)), 4) if len(e) else None,
                "p90": round(float(np.percentile(e, 90)), 4) if len(e) else None,
                "mean": round(float(e.mean()), 4) if len(e) else None,
            },
            "depth_bias_m": round(float(dz.mean()), 4) if len(dz) else None,
            "centre_minus_smallest_depth_m": round(float(np.mean(self.surface_gap_m)), 4)
            if self.surface_gap_m
            else None,
            "spots_out_of_view_skipped": self.out_of_view,
            "recall_by_distance": {
                f"{k:.1f}": round(v[1] / max(1, v[0]), 3) for k, v in sorted(self.by_distance.items())
            },
        }


def evaluate(
    seed: int = 0,
    distances_m: tuple[float, ...] = (0.8, 1.2, 1.6, 2.0, 2.5),
    heights_m: tuple[float, ...] = (0.3, 0.6, 1.0),
    laterals_m: tuple[float, ...] = (-0.3, 0.0, 0.3),
    frames_per_spot: int = 3,
    negatives: int = 10,
    tp_radius_m: float = 0.15,
    use_yaw: bool = False,
) -> DetectStats:
    from resight import geometry, vehicles
    from resight_sim.lockstep import SimConfig, Simulation

    sim: Any = Simulation(SimConfig(seed=seed, drones=1))
    rng = np.random.default_rng([seed, 5])
    det = DroneDetector(geometry.K_of(sim.rover_intrinsics))
    rgb, depth, T_wc = sim.rover_rgbd()
    det.learn_background(rgb, depth)
    drone = sim.drone("0")
    T_wb_rover = sim.rover.T_world_base
    st = DetectStats()

    def place(x_b: float, y_b: float, z: float, yaw: float) -> F64:
        p = T_wb_rover @ np.array([x_b, y_b, 0.0, 1.0])
        drone.place(float(p[0]), float(p[1]), z - vehicles.DRONE_HALF_H_M, yaw)
        sim._sync_world()  # noqa: SLF001 (a static scene: no time step wanted)
        return np.asarray(drone.T_world_body[:3, 3], dtype=np.float64)

    K = geometry.K_of(sim.rover_intrinsics)
    W, H = sim.rover_intrinsics.width, sim.rover_intrinsics.height

    def in_view(truth: F64) -> str:
        """ "in" (centre inside the image), "out" (the whole body outside) or "partial"."""
        Xc = (geometry.inv_T(sim.rover.T_world_camera) @ np.append(truth, 1.0))[:3]
        if Xc[2] <= 0.1:
            return "out"
        u, v = K[0, 0] * Xc[0] / Xc[2] + K[0, 2], K[1, 1] * Xc[1] / Xc[2] + K[1, 2]
        if 15 <= u < W - 15 and 15 <= v < H - 15:
            return "in"
        r = K[0, 0] * 0.08 / Xc[2]  # the body's half diagonal in pixels, with a margin
        if u < -r or u > W + r or v < -r or v > H + r:
            return "out"
        return "partial"

    def frame(truth: F64 | None, yaw: float) -> None:
        rgb, depth, T_wc = sim.rover_rgbd()
        d = det.detect(rgb, depth, T_wc, yaw if use_yaw else None)
        if truth is None:
            st.negatives += 1
            st.neg_detections += int(d is not None)
            st.false_pos += int(d is not None)
            return
        st.positives += 1
        if d is None:
            return
        err = float(np.linalg.norm(d.position_world_m - truth))
        if err <= tp_radius_m:
            st.true_pos += 1
            st.errors_m.append(err)
            Xc_true = (geometry.inv_T(T_wc) @ np.append(truth, 1.0))[:3]
            st.depth_errors_m.append(float(d.position_camera_m[2] - Xc_true[2]))
            st.surface_gap_m.append(float(Xc_true[2] - d.depth_m))
        else:
            st.false_pos += 1

    cam_x = float(vehicles.ROVER_CAMERA_IN_BASE_M[0])
    for dist in distances_m:
        for h in heights_m:
            for lat in laterals_m:
                yaw = float(rng.uniform(-math.pi, math.pi))
                x0, y0 = cam_x + dist, lat * dist / 1.5
                rec = st.by_distance.setdefault(dist, [0, 0])
                for k in range(frames_per_spot):
                    j = rng.normal(0, 0.02, 3)
                    truth = place(x0 + j[0] + 0.02 * k, y0 + j[1], h + j[2], yaw)
                    seen = in_view(truth)
                    if seen != "in":
                        st.out_of_view += 1
                        if seen == "out":
                            frame(None, yaw)  # in front of the rover but outside its image: a negative
                        continue
                    tp0 = st.true_pos
                    frame(truth, yaw)
                    rec[0] += 1
                    rec[1] += st.true_pos - tp0
        # out of view, between spots: the drone on the floor behind the rover
        for _ in range(max(1, negatives // len(distances_m))):
            place(-0.8 + rng.normal(0, 0.1), rng.normal(0, 0.2), 0.0, 0.0)
            frame(None, 0.0)
    return st


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--use-yaw", action="store_true", help="give the detector the drone's true yaw")
    a = ap.parse_args()
    print(json.dumps(evaluate(a.seed, use_yaw=a.use_yaw).summary()))  # noqa: T201 (the one JSON object)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
