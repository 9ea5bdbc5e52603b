"""The map store's one composition: keyframes and corrections in, the stored log and the map out, no
bus (the live service and the lock-step evaluation both drive this object; the service adds the
threads: the integrator, the stats, the ordering with a reset).

- :meth:`MapStorePipeline.keyframe`: validate, commit to the log (``KeyframeDb``), the ack, and the
  decoded keyframe to fuse (None when refused or already stored);
- :meth:`MapStorePipeline.add`: fuse it into the map (:class:`MapBuilder`);
- :meth:`MapStorePipeline.correction`: rewrite stored poses; True when the map must be rebuilt;
- :meth:`MapStorePipeline.rebuild`: the map again from every stored keyframe with its current pose.
"""

from __future__ import annotations

import logging

from resight.geometry import pose_to_T
from resight.v1 import common_pb2, map_pb2

from resight_map_store.db import KeyframeDb
from resight_map_store.mapping import Decoded, MapBuilder, decode_keyframe

log = logging.getLogger(__name__)


class MapStorePipeline:
    def __init__(self, db: KeyframeDb, builder: MapBuilder) -> None:
        self.db, self.builder = db, builder
        self.refused: dict[str, int] = {}  # bad input by kind ("keyframe refused", "pose correction ignored", ...)

    def _refuse(self, kind: str, why: str) -> None:
        """Count one bad input of ``kind``; only the first of each kind is warned about (a sender of garbage
        floods no log; the counts are in the health message)."""
        n = self.refused[kind] = self.refused.get(kind, 0) + 1
        if n == 1:
            log.warning("%s: %s (the next ones only counted)", kind, why)

    def keyframe(self, kf: map_pb2.MapKeyframe) -> tuple[map_pb2.KeyframeAck, Decoded | None]:
        """(the ack, the keyframe to fuse) — committed (fsynced) before this returns when stored."""
        ack = map_pb2.KeyframeAck(header=common_pb2.Header(), keyframe_id=kf.keyframe_id)
        try:
            decoded = decode_keyframe(kf)
        except ValueError as exc:
            ack.error = f"keyframe {kf.keyframe_id[:60]!r} refused: {exc}"
            self._refuse("keyframe refused", ack.error)
            return ack, None
        new = self.db.insert(kf)
        ack.stored = True
        ack.map_version = self.builder.map.version
        return ack, decoded if new else None

    def add(self, decoded: Decoded) -> int:
        return self.builder.add(decoded)

    def correction(self, msg: map_pb2.PoseCorrection) -> bool:
        """Rewrite the poses a correction names; True when a stored keyframe moved (rebuild)."""
        if len(msg.keyframe_ids) != len(msg.T_world_camera):
            self._refuse(
                "pose correction ignored",
                f"from {msg.vehicle_id[:40]!r}: {len(msg.keyframe_ids)} ids but {len(msg.T_world_camera)} poses",
            )
            return False
        poses: dict[str, common_pb2.Pose] = {}
        for kid, pose in zip(msg.keyframe_ids, msg.T_world_camera, strict=True):
            try:
                pose_to_T(pose)
            except ValueError as exc:
                self._refuse("pose correction ignored", f"for keyframe {kid[:60]!r}: {exc}")
                continue
            poses[kid] = pose
        found = self.db.update_poses(poses)
        missing = set(poses) - set(found)
        if missing:
            self._refuse("pose correction names unknown keyframes", f"{len(missing)}, e.g. {sorted(missing)[0][:60]!r}")
        return bool(found)

    def rebuild(self) -> int:
        """The map from every stored keyframe (its corrected pose); returns how many were fused."""
        self.builder.reset()
        n = 0
        for kf in self.db.iter_keyframes():
            try:
                self.builder.add(decode_keyframe(kf))
                n += 1
            except ValueError as exc:  # stored before a validation rule changed
                log.warning("stored keyframe %s skipped in rebuild: %s", kf.keyframe_id, exc)
        return n
