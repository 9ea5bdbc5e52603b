"""The tracker on the bus: decode → :class:`TrackerPipeline` → encode and publish.

Inputs (per drone ``{id}``, rover ``{rover}``): ``drone/{id}/handover`` (Handover, from the mission's
pre-flight; any drone: an unknown one is refused by name), ``drone/{id}/video`` (DroneVideoFrame: every
frame is received and decoded in order; when the tracker falls behind, only the newest waiting frame is
tracked, the others counted in ``tracker.frames_skipped``),
``drone/{id}/state`` (DroneState), ``drone/{id}/cmd_sent`` (DroneCommand drone_link sent),
``drone/{id}/ack`` (DroneCommandAck: the motion ended), ``rover/{rover}/rgbd`` (RgbdFrame).

Outputs: ``TrackedPose`` on ``drone/{id}/pose``; ``DroneDetection`` on ``rover/{rover}/detection``.

A track survives its process: every drone's track (estimate, covariance, hand-over id, the commanded motion
under way) is written to ``$RESIGHT_RUN_DIR/tracker-{id}.json`` at ``checkpoint_hz``; a tracker started
where a checkpoint saved within ``resume_within_s`` lies takes the track over at its first frame while the
drone flies (a hand-over from the checkpoint's estimate carried forward, its covariance grown by the time
since; the map's anchors and the rover's detections then pull it back in).

Renders of the map (the hand-over's depth, the VO's anchors) are queries to the renderer service
(``render/view``), answered asynchronously on the render thread; when the service misses
``render_deadline_s`` (or ``RESIGHT_TRACKER_RENDER=local``) the view is rendered here from the
tracker's copy of the map store's map (:class:`resight.render.follow.MapFollower`), logged once and
counted in the health message (``tracker.local_renders``).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from resight import paths
from resight.bus import keys
from resight.bus.channels import Closed, FifoChannel, RingChannel
from resight.bus.node import Node, RequestError
from resight.render import render, warmup
from resight.render.client import RendererUnavailable, render_remote
from resight.render.follow import MapFollower
from resight.v1 import common_pb2, drone_pb2, rover_pb2, tracker_pb2

from resight_tracker import fusion
from resight_tracker.pipeline import DroneTrackPipeline, Outputs, RenderAsk, TrackerConfig, TrackerPipeline
from resight_tracker.settings import TrackerSettings
from resight_tracker.vo import RenderedView

log = logging.getLogger(__name__)

WANT = frozenset({"color", "depth"})
M = TypeVar("M")


class TrackerService:
    def __init__(self, node: Node, settings: TrackerSettings) -> None:
        self.node, self.settings = node, settings
        self.pipeline = TrackerPipeline(
            TrackerConfig(
                drone_ids=tuple(settings.drone_ids),
                rover_id=settings.rover_id,
                camera_in_body_m=settings.camera_in_body_m,
                takeoff_height_m=settings.takeoff_height_m,
            )
        )
        self.map = MapFollower(node, min_period_s=settings.map_sync_period_s, name="tracker:map")
        self._lock = threading.Lock()  # the pipeline is driven from several subscriber threads
        self._renders: FifoChannel[RenderAsk] = FifoChannel(64)
        self._render_thread = threading.Thread(target=self._render_loop, name="tracker:render", daemon=True)
        self._service_down_until = 0.0
        self._warned_local = False
        self.remote_renders = 0
        self.local_renders = 0
        self.failed_renders = 0
        self.stale_renders = 0
        self.render_requests = 0
        self.frames_skipped = 0  # decoded drone frames not tracked: a newer one was waiting
        self.video_catch_ups = 0  # H.264 streams joined mid-group from drone_link's units since the key frame
        self._caught_up_at: dict[str, float] = {}
        # how long each render took as the tracker sees it (queued → answer in hand), the last 2048
        self._render_ms: deque[float] = deque(maxlen=2048)
        self._queued_at: dict[str, float] = {}
        self._stats_lock = threading.Lock()  # _emit runs on the subscriber threads and the render thread
        self._pose_pubs = {d: node.publisher(keys.drone_pose(d), tracker_pb2.TrackedPose) for d in settings.drone_ids}
        self._det_pub = node.publisher(keys.rover_detection(settings.rover_id), tracker_pb2.DroneDetection)
        self._stop = threading.Event()
        self._checkpoint_thread = threading.Thread(target=self._checkpoint_loop, name="tracker:checkpoint", daemon=True)

    def start(self) -> None:
        n = self.node
        self._load_checkpoints()
        threading.Thread(target=self.preload, name="tracker:preload", daemon=True).start()
        self.map.start()
        for d in self.settings.drone_ids:
            # every frame, in order (an H.264 unit lost breaks the units after it): each is decoded,
            # the newest waiting one tracked (_on_video)
            ch: FifoChannel[Any] = FifoChannel(self.settings.video_queue)
            n.subscribe(keys.drone_video(d), drone_pb2.DroneVideoFrame, self._on_video(d, ch), channel=ch)
            n.subscribe(keys.drone_state(d), drone_pb2.DroneState, self._per_drone(d, self.pipeline.on_state))
            n.subscribe(
                keys.drone_cmd_sent(d),
                drone_pb2.DroneCommand,
                self._per_drone(d, self.pipeline.on_cmd_sent),
                channel=FifoChannel(64),
            )
            n.subscribe(
                keys.drone_ack(d),
                drone_pb2.DroneCommandAck,
                self._per_drone(d, self.pipeline.on_ack),
                channel=FifoChannel(64),
            )
        n.subscribe(
            keys.vehicle_any("drone", "handover"), tracker_pb2.Handover, self._on_handover, channel=FifoChannel(16)
        )
        # two deep: a frame that arrives while the detector works on the one before is not lost
        n.subscribe(keys.rover_rgbd(self.settings.rover_id), rover_pb2.RgbdFrame, self._on_rgbd, channel=RingChannel(2))
        self._render_thread.start()
        self._checkpoint_thread.start()

    # -- the checkpoint -------------------------------------------------------------------------------
    def checkpoint_path(self, drone_id: str) -> Path:
        return paths.run_dir() / f"tracker-{drone_id}.json"

    def _load_checkpoints(self) -> None:
        for d in self.settings.drone_ids:
            path = self.checkpoint_path(d)
            try:
                snap = json.loads(path.read_text())
            except FileNotFoundError:
                continue
            except (OSError, ValueError) as exc:
                log.warning("tracker checkpoint %s unreadable (%s): not resumed", path, exc)
                continue
            age_s = (time.time_ns() - int(snap.get("saved_ns", 0))) * 1e-9 if isinstance(snap, dict) else math.inf
            if age_s > self.settings.resume_within_s:
                log.info("tracker checkpoint %s is %.0f s old: not resumed", path, age_s)
                continue
            try:
                self.pipeline.drone(d).resume(snap)
            except ValueError as exc:
                log.warning("%s: not resumed", exc)
                continue
            log.warning("drone %s: track %s checkpointed %.1f s ago: taken over at the next frame in flight",
                        d, snap.get("handover_id"), age_s)  # fmt: skip

    def _checkpoint_loop(self) -> None:
        period = 1.0 / self.settings.checkpoint_hz
        while not self._stop.wait(period):
            for d, track in self.pipeline.drones.items():
                with self._lock:
                    snap = track.checkpoint()
                if snap is None:
                    continue
                text = json.dumps({**snap, "saved_ns": time.time_ns()}, separators=(",", ":"))
                path = self.checkpoint_path(d)
                try:
                    paths.write_atomic(path, text)
                except OSError as exc:
                    self.node.warn_once("tracker checkpoint", f"tracker checkpoint {path} not written: {exc}")

    @staticmethod
    def preload() -> None:
        """What the first hand-over needs, loaded while nothing waits for it: filterpy (scipy.stats)
        and the render kernels (the local fallback)."""
        fusion.preload()
        warmup()

    def close(self) -> None:
        self._stop.set()
        self._renders.close()
        self._render_thread.join(timeout=3.0)
        self.map.close()

    def health_counters(self) -> dict[str, float]:
        with self._stats_lock:
            ms = np.asarray(self._render_ms, np.float64)
        p50, p99 = (float(np.percentile(ms, 50)), float(np.percentile(ms, 99))) if len(ms) else (0.0, 0.0)
        trackers = [d.tracker for d in self.pipeline.drones.values() if d.tracker is not None]
        return {
            "tracker.frames_seen": float(sum(d.frames_seen for d in self.pipeline.drones.values())),
            "tracker.frames_tracked": float(sum(d.frames_tracked for d in self.pipeline.drones.values())),
            "tracker.frames_decoded": float(sum(d.frames_decoded for d in self.pipeline.drones.values())),
            "tracker.frames_skipped": float(self.frames_skipped),
            "tracker.h264_gaps": float(sum(d.h264.gaps for d in self.pipeline.drones.values() if d.h264)),
            "tracker.h264_errors": float(sum(d.h264.errors for d in self.pipeline.drones.values() if d.h264)),
            "tracker.render_requests": float(self.render_requests),
            "tracker.render_ms_p50": p50,  # over the last 2048 renders
            "tracker.render_ms_p99": p99,
            "tracker.remote_renders": float(self.remote_renders),
            "tracker.local_renders": float(self.local_renders),
            "tracker.failed_renders": float(self.failed_renders),
            "tracker.stale_renders": float(self.stale_renders),
            "tracker.map_points": float(len(self.map.map)),
            "tracker.video_catch_ups": float(self.video_catch_ups),
            "tracker.resumed": float(sum(d.resumed for d in self.pipeline.drones.values())),
            "tracker.reseats": float(sum(t.reseats for t in trackers)),
            "tracker.range_fixes": float(sum(t.range_fixes for t in trackers)),
            "tracker.detections_below_range": float(sum(t.detections_below_range for t in trackers)),
            "tracker.detector_moving_frames": float(
                self.pipeline.detector.moving_frames if self.pipeline.detector is not None else 0
            ),
        }

    # -- inputs -------------------------------------------------------------------------------
    def _per_drone(self, drone_id: str, fn: Callable[[str, M], object]) -> Callable[[M, str], None]:
        def handler(msg: M, _key: str) -> None:
            with self._lock:
                out = fn(drone_id, msg)
            if isinstance(out, Outputs):
                self._emit(out)

        return handler

    def _on_video(self, drone_id: str, ch: FifoChannel[Any]) -> Callable[[drone_pb2.DroneVideoFrame, str], None]:
        track = self.pipeline.drone(drone_id)

        def handler(msg: drone_pb2.DroneVideoFrame, _key: str) -> None:
            # decoded outside the lock (only this thread decodes this drone's video), tracked under it
            self._catch_up(drone_id, track, msg)
            img = track.decode(msg)
            if img is None:
                return
            if len(ch) > 0:  # a newer frame waits: decode that one before tracking
                self.frames_skipped += 1
                with self._lock:
                    track.latest_image = img
                return
            with self._lock:
                out = track.on_video(msg, image=img)
            self._emit(out)

        return handler

    def _catch_up(self, drone_id: str, track: DroneTrackPipeline, msg: drone_pb2.DroneVideoFrame) -> None:
        """Joining an H.264 stream mid-group (a restarted tracker, a lost unit): rather than wait up to a
        group for the next key frame, ask drone_link for the units since the last one and decode those
        before ``msg`` (counted in ``tracker.video_catch_ups``; at most once a second)."""
        if msg.image.encoding != "h264" or msg.keyframe or (track.h264 is not None and track.h264.synced):
            return
        now = time.monotonic()
        if now - self._caught_up_at.get(drone_id, -math.inf) < 1.0:
            return
        self._caught_up_at[drone_id] = now
        try:
            group = self.node.request(
                keys.drone_video_group(drone_id), common_pb2.Header(stamp_ns=time.time_ns()),
                drone_pb2.DroneVideoGroup, timeout_s=0.5,
            )  # fmt: skip
        except RequestError as exc:
            log.debug("drone %s: no video group to catch up with: %s", drone_id, exc)
            return
        units = [f for f in group.frames if f.seq < msg.seq]
        if not units or not units[0].keyframe:
            return
        if track.h264 is not None:  # going back to the group's key frame is a catch-up, not a new stream
            track.h264.reset()
        for unit in units:
            try:
                track.decode(unit)
            except ValueError as exc:
                self.node.warn_once(keys.drone_video_group(drone_id), str(exc))
                return
        self.video_catch_ups += 1
        log.info("drone %s: caught up with the video stream from %d units since its key frame", drone_id, len(units))

    def _on_handover(self, msg: tracker_pb2.Handover, key: str) -> None:
        _kind, drone_id, _topic = keys.parse_vehicle(key, self.node.settings.key_prefix)
        with self._lock:
            out = self.pipeline.on_handover(msg, drone_id)
        self._emit(out)

    def _on_rgbd(self, msg: rover_pb2.RgbdFrame, _key: str) -> None:
        # the detector (~1 ms a frame) runs outside the lock: only this thread uses it
        det = self.pipeline.detect(msg)
        with self._lock:
            out = self.pipeline.fuse(msg, det)
        self._emit(out)

    # -- outputs ------------------------------------------------------------------------------
    def _emit(self, out: Outputs) -> None:
        for pose in out.poses:
            self._pose_pubs[pose.drone_id].put(pose)
        for det in out.detections:
            self._det_pub.put(det)
        for ask in out.renders:
            with self._stats_lock:
                self.render_requests += 1
                self._queued_at[ask.request_id] = time.monotonic()
            if not self._renders.put(ask):
                self.failed_renders += 1
                with self._stats_lock:
                    self._queued_at.pop(ask.request_id, None)
                log.warning("render queue full: %s dropped", ask.request_id)
                with self._lock:
                    self._answer(ask, None)

    # -- renders ------------------------------------------------------------------------------
    def _render_loop(self) -> None:
        while True:
            try:
                ask = self._renders.get(0.5)
            except Closed:
                return
            if ask is None:
                continue
            view = self._render(ask)
            with self._stats_lock:
                t_q = self._queued_at.pop(ask.request_id, None)
                if t_q is not None:
                    self._render_ms.append(1000.0 * (time.monotonic() - t_q))
            with self._lock:
                out = self._answer(ask, view)
            self._emit(out)

    def _answer(self, ask: RenderAsk, view: RenderedView | None) -> Outputs:
        try:
            return self.pipeline.on_render(ask, view)
        except ValueError as exc:  # the track moved on (a new hand-over) while the render was out
            self.node.warn_once(keys.RENDER_VIEW, str(exc))
            return Outputs()

    def _render(self, ask: RenderAsk) -> RenderedView | None:
        T = ask.T_world_camera
        if self.settings.render == "service" and time.monotonic() >= self._service_down_until:
            try:
                deadline = self.settings.render_deadline_s
                v = render_remote(self.node, [T], ask.intrinsics, want=WANT, timeout_s=deadline)[0]
                self.remote_renders += 1
                if self.map.current(v.map_version):
                    return RenderedView(v.color, v.depth_m, T)
                # the renderer's copy predates the map store's last reset (another world): not that
                self.stale_renders += 1
                time.sleep(0.1)  # it pulls the new map within its sync period; ask again then
                return None
            except RendererUnavailable as exc:
                self._service_down_until = time.monotonic() + self.settings.render_retry_s
                if not self._warned_local:
                    self._warned_local = True
                    log.warning(
                        "renderer service missed the %.2f s deadline (%s): rendering locally from the tracker's "
                        "map copy (counted in tracker.local_renders)",
                        self.settings.render_deadline_s,
                        exc,
                    )
            except ValueError as exc:
                log.warning("renderer service refused %s: %s", ask.request_id, exc)
                self.failed_renders += 1
                return None
        pmap = self.map.map
        if len(pmap) == 0 or not self.map.current(pmap.version):
            self.failed_renders += 1
            return None
        v = render(pmap, np.asarray(T, np.float64), ask.intrinsics, want=WANT)
        self.local_renders += 1
        return RenderedView(v.color, v.depth_m, T)
