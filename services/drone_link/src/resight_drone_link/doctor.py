"""``resight doctor``'s Tello check (see :mod:`resight.doctor`): each configured drone answers
``command`` at its address and reports its SDK version, battery and Wi-Fi signal.

Only the address in ``RESIGHT_DRONE_LINK_DRONES`` is ever spoken to (the default is the simulator's
emulator on loopback). A drone the drone link reports flying is not spoken to: the Tello answers a
manoeuvre to whoever spoke last, so a query in flight could take the link's reply; its link status
on the bus is reported instead.
"""

from __future__ import annotations

import socket
import threading
import time
from typing import Any

from pydantic import ValidationError
from resight.bus import keys
from resight.doctor import Check, Context
from resight.settings import describe_error
from resight.v1 import drone_pb2

from resight_drone_link.settings import DroneLinkSettings, DroneSpec

MIN_BATTERY_PCT = 20.0  # below this the Tello refuses to take off ("No valid imu" / low battery)
FIX_UNREACHABLE = (
    "power the Tello on and join its Wi-Fi (TELLO-xxxxxx) from this host, or set RESIGHT_DRONE_LINK_DRONES "
    "to its address (a Tello EDU in station mode: the address your router gave it); on the simulator start "
    "the sim (resight up)"
)


def ask(sock: socket.socket, addr: tuple[str, int], text: str, timeout_s: float) -> str:
    """Send one SDK command to ``addr`` and return the reply (TimeoutError when none comes);
    datagrams from any other address are ignored."""
    sock.sendto(text.encode(), addr)
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"no reply to {text!r} within {timeout_s:g} s")
        sock.settimeout(left)
        try:
            data, peer = sock.recvfrom(2048)
        except TimeoutError:
            continue
        if peer[:2] == addr:
            return data.decode("utf-8", "replace").strip()


def _int_reply(reply: str, what: str) -> int:
    try:
        return int(float(reply))
    except ValueError:
        raise ValueError(f"{what} reply is not a number: {reply[:30]!r}") from None


def check_tello(spec: DroneSpec, timeout_s: float, link: drone_pb2.DroneLinkStatus | None = None) -> Check:
    name = f"tello/{spec.id}"
    where = f"udp {spec.host}:{spec.port}"
    if link is not None and link.flying:
        return Check(
            name,
            True,
            f"flying (drone_link connected: {link.connected}, state age {link.state_age_s:.2f} s): "
            "not queried in flight",
        )
    addr = (spec.host, spec.port)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            reply = ask(sock, addr, "command", timeout_s)
            if reply != "ok":
                return Check(name, False, f"{where} answered 'command' with {reply[:40]!r}", FIX_UNREACHABLE)
            sdk = ask(sock, addr, "sdk?", timeout_s)
            battery = _int_reply(ask(sock, addr, "battery?", timeout_s), "battery?")
            wifi = ask(sock, addr, "wifi?", timeout_s)
        except (TimeoutError, OSError) as exc:
            return Check(name, False, f"no Tello at {where}: {exc}", FIX_UNREACHABLE)
        except ValueError as exc:
            return Check(name, False, f"{where}: {exc}", "update the Tello's firmware (SDK 2.0 or later)")
    detail = f"{where}: SDK {sdk}, battery {battery} %, Wi-Fi SNR {wifi}"
    if battery < MIN_BATTERY_PCT:
        return Check(name, False, f"{detail}: battery below {MIN_BATTERY_PCT:g} %", "charge or swap the battery")
    return Check(name, True, detail)


def _link_statuses(ctx: Context, drone_ids: list[str]) -> dict[str, drone_pb2.DroneLinkStatus]:
    """The drone link's status of each drone heard within ``ctx.timeout_s`` (2 Hz), when it is alive."""
    if ctx.node is None or not ctx.alive("drone_link"):
        return {}
    got: dict[str, drone_pb2.DroneLinkStatus] = {}
    lock = threading.Lock()
    done = threading.Event()

    def on_status(msg: drone_pb2.DroneLinkStatus, _key: str) -> None:
        with lock:
            got[msg.drone_id] = msg
            if all(d in got for d in drone_ids):
                done.set()

    channels: list[Any] = [
        ctx.node.subscribe(keys.drone_link(d), drone_pb2.DroneLinkStatus, on_status) for d in drone_ids
    ]
    done.wait(ctx.timeout_s)
    for ch in channels:
        ctx.node.unsubscribe(ch)
    with lock:
        return dict(got)


def checks(ctx: Context) -> list[Check]:
    try:
        settings = DroneLinkSettings()
    except ValidationError as exc:
        return [Check("tello", False, describe_error(exc, "RESIGHT_DRONE_LINK_"), "correct the setting named")]
    links = _link_statuses(ctx, [d.id for d in settings.drones])
    return [check_tello(spec, ctx.timeout_s, links.get(spec.id)) for spec in settings.drones]
