// The live stream's topics: what /ws sends and where it comes from (the bus keys are in the "meta"
// topic's `panels`, with the dashboard's key prefix). Text messages are JSON {"topic", "data"};
// binary frames are a 4-byte big-endian header length, a JSON header {"type", ...}, then the payload.
// The dashboard's bus side (resight_dashboard/bridge/) posts them; state.js keeps the latest of each
// in S.telemetry[topic], and stream.js hands each to its panel.

export const TOPICS = {
  // text (JSON)
  "meta": "vehicles {drones, rovers}, panels {panel: bus key}, deck_size_m, depth_max_m: the layout",
  "services": "{services: [{service, instance, alive, since_s, status, cpu_pct, rss_mb, uptime_s, rates}]} — " +
    "liveliness resight/alive/** + heartbeats resight/health/**, once a second",
  "ready": "{drones: {id: {ready, waiting_for: [..], summary}}} — what each drone's mission still waits for " +
    "(resight.readiness, as `resight status`), once a second",
  "streams": "{streams: [{stream, frames, ...}]} — the camera streams seen",
  "trajectories": "{trajectories: {\"rover/<id>/estimate|odom|truth\", \"drone/<id>/estimate|truth\": [[x, y], ...]}}",
  "mission/status": "MissionStatus as JSON (resight/mission/status), one per drone (drone_id)",
  "map/stats": "MapStats as JSON (resight/map/stats)",
  "map/status": "{ok, count, source_points, map_version} or {ok: false, error} — the last map fetch",
  "drone/<id>/state": "DroneState as JSON (resight/drone/<id>/state)",
  "drone/<id>/pose": "TrackedPose as JSON plus ellipse_95 {a_m, b_m, angle_rad} (resight/drone/<id>/pose)",
  "drone/<id>/link": "DroneLinkStatus as JSON (resight/drone/<id>/link)",
  "drone/<id>/render_status": "{ok, error} of the renderer's view query",
  "rover/<id>/pose": "RoverPose as x_m, y_m, yaw_rad (resight/rover/<id>/pose)",
  "rover/<id>/odom": "WheelOdometry as x_m, y_m, yaw_rad (resight/rover/<id>/odom)",
  "rover/<id>/detection": "DroneDetection as JSON (resight/rover/<id>/detection)",
  "truth/<kind>/<id>": "TruthPose as x_m, y_m, yaw_rad (resight/sim/truth/<kind>/<id>; the simulator only)",
  // binary frames, by header.type
  "image": "header {stream: rover/<id>/color|depth, drone/<id>/video|render, seq, stamp_ns, width, height, ...}, " +
    "payload a JPEG",
  "map": "header {count, source_points, map_version}, payload count × 2 float32 x, y then count × 3 uint8 colours",
};
