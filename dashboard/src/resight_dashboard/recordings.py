"""Start / stop a recording with the recorder (``resight record -o FILE``) and list recordings."""

from __future__ import annotations

import importlib.util
import json
import logging
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from resight.settings import BusSettings

log = logging.getLogger(__name__)

NAME = re.compile(r"^[A-Za-z0-9_.-]{1,80}$")
RECORDER_MODULE = "resight_recorder.cli_record"


class RecorderError(RuntimeError):
    """A recording control that cannot be done; ``status`` is the HTTP status to answer with."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


@dataclass
class Active:
    name: str
    path: Path
    proc: subprocess.Popen[bytes]
    started_t: float
    log_path: Path


def recorder_installed() -> bool:
    try:
        return importlib.util.find_spec(RECORDER_MODULE) is not None
    except ModuleNotFoundError:
        return False


def bus_env(bus: BusSettings) -> dict[str, str]:
    """Environment that puts a child process on the same bus (same router, same key prefix)."""
    return {
        "RESIGHT_BUS_MODE": "client" if bus.mode == "router" else bus.mode,
        "RESIGHT_BUS_CONNECT": json.dumps(bus.connect if bus.mode != "router" else bus.listen),
        "RESIGHT_BUS_KEY_PREFIX": bus.key_prefix,
    }


class Recordings:
    """One recording at a time, run as a child process; files live in ``directory``."""

    def __init__(self, directory: Path, bus: BusSettings, stop_timeout_s: float = 10.0, enabled: bool = True) -> None:
        self.enabled = enabled
        self.ready_timeout_s = 10.0
        self.directory = directory
        self.bus = bus
        self.stop_timeout_s = stop_timeout_s
        self._lock = threading.Lock()
        self._active: Active | None = None

    def list(self) -> list[dict[str, object]]:
        if not self.directory.is_dir():
            return []
        out: list[dict[str, object]] = []
        active = self._active.path if self._active is not None else None
        for p in sorted(self.directory.glob("*.mcap"), key=lambda q: q.stat().st_mtime, reverse=True):
            st = p.stat()
            out.append({"name": p.name, "bytes": st.st_size, "modified_ns": st.st_mtime_ns, "recording": p == active})
        return out

    def path_of(self, name: str) -> Path:
        if not NAME.match(name) or not name.endswith(".mcap"):
            raise RecorderError(404, f"no recording named {name!r}")
        p = self.directory / name
        if not p.is_file():
            raise RecorderError(404, f"no recording named {name!r}")
        return p

    def status(self) -> dict[str, object]:
        with self._lock:
            self._reap()
            a = self._active
            return {
                "enabled": self.enabled,
                "installed": recorder_installed(),
                "recording": a is not None,
                "name": a.name if a else None,
                "elapsed_s": round(time.monotonic() - a.started_t, 1) if a else None,
                "bytes": a.path.stat().st_size if a and a.path.exists() else 0,
            }

    def _reap(self) -> str | None:
        """Forget a recorder that exited on its own; the tail of its log when it did."""
        a = self._active
        if a is None or a.proc.poll() is None:
            return None
        self._active = None
        tail = _tail(a.log_path)
        log.warning("recorder for %s exited with code %s: %s", a.name, a.proc.returncode, tail)
        return tail

    def start(self, name: str | None) -> dict[str, object]:
        if not self.enabled:
            raise RecorderError(503, "recording is disabled (RESIGHT_DASHBOARD_RECORDER=false)")
        if not recorder_installed():
            raise RecorderError(503, f"recorder not installed ({RECORDER_MODULE} is missing)")
        stem = name or time.strftime("rec-%Y%m%d-%H%M%S")
        if stem.endswith(".mcap"):
            stem = stem[: -len(".mcap")]
        if not NAME.match(stem):
            raise RecorderError(422, f"recording name {stem!r}: use 1-80 letters, digits, '_', '-', '.'")
        with self._lock:
            self._reap()
            if self._active is not None:
                raise RecorderError(409, f"already recording {self._active.name}")
            self.directory.mkdir(parents=True, exist_ok=True)
            path = self.directory / f"{stem}.mcap"
            if path.exists():
                raise RecorderError(409, f"recording {path.name} already exists")
            log_path = self.directory / f".{stem}.log"
            cmd = [
                sys.executable,
                "-c",
                "import sys; from resight.cli import main; sys.exit(main())",
                "record",
                "-o",
                str(path),
            ]
            env = {**os.environ, **bus_env(self.bus)}
            with open(log_path, "wb") as logf:
                proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=logf, env=env)
            self._active = Active(path.name, path, proc, time.monotonic(), log_path)
        # A recorder that fails at once (bad settings, no router) is reported now, not at stop.
        try:
            proc.wait(timeout=0.5)
        except subprocess.TimeoutExpired:
            return {"name": path.name, "pid": proc.pid}
        with self._lock:
            tail = self._reap() or ""
        raise RecorderError(503, f"recorder exited at once (code {proc.returncode}): {tail}")

    def stop(self) -> dict[str, object]:
        with self._lock:
            tail = self._reap()
            a = self._active
            if a is None:
                if tail is not None:
                    raise RecorderError(503, f"the recorder had already exited: {tail}")
                raise RecorderError(409, "not recording")
            self._active = None
        # A recorder interrupted while it is still importing writes nothing: wait until it has
        # opened its file (it handles SIGINT from then on), at most a few seconds.
        deadline = time.monotonic() + self.ready_timeout_s
        while not a.path.exists() and a.proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        a.proc.send_signal(signal.SIGINT)
        try:
            code = a.proc.wait(timeout=self.stop_timeout_s)
        except subprocess.TimeoutExpired:
            a.proc.terminate()
            try:
                code = a.proc.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                a.proc.kill()
                code = a.proc.wait()
        size = a.path.stat().st_size if a.path.exists() else 0
        return {
            "name": a.name,
            "exit_code": code,
            "bytes": size,
            "elapsed_s": round(time.monotonic() - a.started_t, 1),
        }

    def close(self) -> None:
        if self._active is not None:
            try:
                self.stop()
            except RecorderError as exc:
                log.warning("stopping the recorder at shutdown: %s", exc)


def _tail(path: Path, n: int = 400) -> str:
    try:
        return path.read_bytes()[-n:].decode(errors="replace").strip()
    except OSError:
        return ""
