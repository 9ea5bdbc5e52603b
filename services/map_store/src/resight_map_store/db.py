"""The durable keyframe log: SQLite in WAL mode with ``synchronous=FULL``.

Why FULL and not NORMAL: in WAL mode NORMAL already survives a process crash (``kill -9``: the
committed transaction is in the WAL file, which the OS keeps), but it may lose the last commits
on power loss or a kernel crash because the WAL is not fsynced at each commit. The store acks a
keyframe only after ``commit()`` returns, and an ack is a promise, so every commit fsyncs the WAL
(FULL). The cost is one fsync per keyframe (milliseconds) at a keyframe rate of about 1 Hz.
The WAL is checkpointed automatically (every 1000 pages) and on close.

Each keyframe is stored as its serialized ``MapKeyframe`` (image, depth, pose, intrinsics, source
vehicle, exactly as received) plus indexed columns; a pose correction rewrites the ``pose``
column (a serialized ``Pose``), never the original message.
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Iterator
from pathlib import Path

from resight.v1 import common_pb2, map_pb2

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (
    key          TEXT PRIMARY KEY,
    value        INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS keyframes (
    seq          INTEGER PRIMARY KEY AUTOINCREMENT,
    keyframe_id  TEXT NOT NULL UNIQUE,
    vehicle_id   TEXT NOT NULL,
    source       INTEGER NOT NULL,
    stamp_ns     INTEGER NOT NULL,
    pose         BLOB NOT NULL,
    message      BLOB NOT NULL
);
"""


class KeyframeDb:
    """Thread-safe (one connection, one lock) keyframe log."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._con = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None)
        self._con.execute("PRAGMA journal_mode=WAL")
        self._con.execute("PRAGMA synchronous=FULL")
        self._con.execute("PRAGMA busy_timeout=5000")
        self._con.executescript(SCHEMA)
        mode = self._con.execute("PRAGMA journal_mode").fetchone()[0]
        if str(mode).lower() != "wal":
            raise RuntimeError(f"{self.path}: SQLite refused WAL mode (got {mode!r})")

    def next_epoch(self) -> int:
        """One more than the last call's answer, durably (1 the first time): a store process counts its
        map versions from ``epoch << 32`` up, above every version any process before it published."""
        with self._lock:
            self._con.execute("BEGIN IMMEDIATE")
            try:
                row = self._con.execute("SELECT value FROM meta WHERE key = 'epoch'").fetchone()
                epoch = (int(row[0]) if row else 0) + 1
                self._con.execute(
                    "INSERT INTO meta (key, value) VALUES ('epoch', ?) ON CONFLICT(key) DO UPDATE SET value = ?",
                    (epoch, epoch),
                )
                self._con.execute("COMMIT")
            except BaseException:
                self._con.execute("ROLLBACK")
                raise
            return epoch

    def insert(self, kf: map_pb2.MapKeyframe) -> bool:
        """Commit a keyframe; False when its id was already stored (idempotent re-send)."""
        with self._lock:
            cur = self._con.execute(
                "INSERT INTO keyframes (keyframe_id, vehicle_id, source, stamp_ns, pose, message) "
                "VALUES (?, ?, ?, ?, ?, ?) ON CONFLICT(keyframe_id) DO NOTHING",
                (
                    kf.keyframe_id,
                    kf.vehicle_id,
                    int(kf.source),
                    int(kf.header.stamp_ns),
                    kf.T_world_camera.SerializeToString(),
                    kf.SerializeToString(),
                ),
            )
            return cur.rowcount == 1

    def has(self, keyframe_id: str) -> bool:
        with self._lock:
            return (
                self._con.execute("SELECT 1 FROM keyframes WHERE keyframe_id = ?", (keyframe_id,)).fetchone()
                is not None
            )

    def update_poses(self, poses: dict[str, common_pb2.Pose]) -> list[str]:
        """Rewrite the poses of stored keyframes in one transaction; returns the ids found."""
        found = []
        with self._lock:
            self._con.execute("BEGIN IMMEDIATE")
            try:
                for kid, pose in poses.items():
                    cur = self._con.execute(
                        "UPDATE keyframes SET pose = ? WHERE keyframe_id = ?", (pose.SerializeToString(), kid)
                    )
                    if cur.rowcount:
                        found.append(kid)
                self._con.execute("COMMIT")
            except BaseException:
                self._con.execute("ROLLBACK")
                raise
        return found

    def clear(self) -> int:
        """Delete every keyframe in one committed transaction; returns how many there were."""
        with self._lock:
            self._con.execute("BEGIN IMMEDIATE")
            try:
                n = int(self._con.execute("DELETE FROM keyframes").rowcount)
                self._con.execute("COMMIT")
            except BaseException:
                self._con.execute("ROLLBACK")
                raise
        return n

    def count(self) -> int:
        with self._lock:
            return int(self._con.execute("SELECT COUNT(*) FROM keyframes").fetchone()[0])

    def ids(self) -> list[str]:
        with self._lock:
            return [r[0] for r in self._con.execute("SELECT keyframe_id FROM keyframes ORDER BY seq")]

    def iter_keyframes(self) -> Iterator[map_pb2.MapKeyframe]:
        """Every keyframe in arrival order, with its current (possibly corrected) pose."""
        with self._lock:
            rows = self._con.execute("SELECT message, pose FROM keyframes ORDER BY seq").fetchall()
        for message, pose in rows:
            kf = map_pb2.MapKeyframe.FromString(message)
            kf.T_world_camera.CopyFrom(common_pb2.Pose.FromString(pose))
            yield kf

    def close(self) -> None:
        with self._lock:
            try:
                self._con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            finally:
                self._con.close()
