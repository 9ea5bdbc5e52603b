"""Stand-in for the ``eclipse/zenoh`` image's ``zenohd``: a Zenoh router from the eclipse-zenoh package.

For machines that cannot pull the official image. It takes the zenohd flags compose.yaml gives
(``-l/--listen``, ``-e/--connect``, ``-c/--config``, ``--no-multicast-scouting``, ``--rest-http-port``) and
answers the REST plugin's admin query the healthcheck asks, ``GET /@/*/router``, with this router's
``[{"key": "@/<zid>/router", "value": {...}, "encoding": "application/json"}]``; any other
``GET /<key expression>`` is a Zenoh get, answered like the REST plugin (key, value, encoding per reply).
Stops on SIGTERM or SIGINT.
"""

from __future__ import annotations

import argparse
import base64
import json
import logging
import signal
import threading
import urllib.parse
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import zenoh

log = logging.getLogger("zenohd-stand-in")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="zenohd", description=__doc__.splitlines()[0])
    p.add_argument("-c", "--config", help="a zenohd JSON5 configuration file, applied first")
    p.add_argument("-l", "--listen", action="append", default=[], help="endpoint to listen on (repeatable)")
    p.add_argument("-e", "--connect", action="append", default=[], help="endpoint to connect to (repeatable)")
    p.add_argument("--no-multicast-scouting", action="store_true", help="disable multicast scouting")
    p.add_argument("--rest-http-port", default="8000", help="REST port: a number, <ip>:<port>, or none (default 8000)")
    return p.parse_args(argv)


def make_config(args: argparse.Namespace) -> zenoh.Config:
    conf = zenoh.Config.from_file(args.config) if args.config else zenoh.Config()
    conf.insert_json5("mode", '"router"')
    if args.listen:
        conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    if args.connect:
        conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    if args.no_multicast_scouting:
        conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def rest_address(value: str) -> tuple[str, int] | None:
    """zenohd's --rest-http-port: ``8000`` (every interface), ``127.0.0.1:8000``, or ``none``."""
    if value.lower() == "none":
        return None
    host, _, port = value.rpartition(":")
    return (host or "0.0.0.0", int(port))


def reply_json(sample: zenoh.Sample) -> dict[str, Any]:
    payload = sample.payload.to_bytes()
    try:
        value: Any = json.loads(payload)
    except ValueError:
        try:
            value = payload.decode()
        except UnicodeDecodeError:
            value = base64.b64encode(payload).decode()
    return {"key": str(sample.key_expr), "value": value, "encoding": str(sample.encoding)}


class Router:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.session = zenoh.open(make_config(args))
        self.zid = str(self.session.info.zid())

    def admin(self) -> list[dict[str, Any]]:
        info = self.session.info
        value = {
            "zid": self.zid,
            "mode": "router",
            "listen": self.args.listen,
            "connect": self.args.connect,
            "routers": [str(z) for z in info.routers_zid()],
            "peers": [str(z) for z in info.peers_zid()],
        }
        return [{"key": f"@/{self.zid}/router", "value": value, "encoding": "application/json"}]

    def get(self, selector: str) -> list[dict[str, Any]]:
        out = []
        for reply in self.session.get(selector, timeout=2.0):
            if reply.ok is not None:
                out.append(reply_json(reply.ok))
        return out

    def close(self) -> None:
        self.session.close()


def make_handler(router: Router) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 (http.server's name)
            path = urllib.parse.unquote(self.path.split("?", 1)[0]).lstrip("/")
            if not path:
                self._send(400, {"error": "GET /<key expression>"})
                return
            try:
                body = router.admin() if path in ("@/*/router", f"@/{router.zid}/router") else router.get(path)
            except (zenoh.ZError, ValueError) as exc:
                self._send(400, {"error": f"{path}: {exc}"})
                return
            self._send(200, body)

        def _send(self, code: int, body: object) -> None:
            data = json.dumps(body).encode()
            self.send_response(code)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (http.server's signature)
            log.debug(format, *args)

    return Handler


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    args = parse_args(argv)
    router = Router(args)
    log.info("router %s listening on %s", router.zid, ", ".join(args.listen) or "zenoh's default")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    server = None
    address = rest_address(args.rest_http_port)
    if address is not None:
        server = ThreadingHTTPServer(address, make_handler(router))
        threading.Thread(target=server.serve_forever, name="rest", daemon=True).start()
        log.info("REST on http://%s:%d/", *address)
    stop.wait()
    if server is not None:
        server.shutdown()
    router.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
