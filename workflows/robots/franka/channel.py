"""The rig's side channel: what a franky-sim rig tells its driver that libfranka cannot carry.

Simulation only. libfranka's protocol carries the arm (joints, poses, the external wrench); a real
cell has no sensor for the powder on the vial's inner wall, so a real run has no side channel and
reports the powder as not measured. The simulated rig (``rig.py``) knows the powder it models and
accepts fault commands for tests, and says so over this channel: one JSON object per line each way,
over TCP on loopback, one request answered by one reply.

Requests (``{"cmd": ...}``) and their replies:

- ``hello``: ``{"sectors", "bands"}``, the powder map's shape.
- ``powder``: ``{"cells", "initial"}``, the powder map now and before the run (fractions of a coat).
- ``probe``: ``{"removed", "tilt", "wall_force"}``, powder removed since the last probe (fraction of
  the vial's powder), the vial's tilt (rad) and the blade's normal force on the wall (N).
- ``wrench``: ``{"force", "torque"}``, the contact wrench on the scraper at the flange, base frame
  (what a flange force-torque sensor reads; ``ft_sensor`` runs use it).
- ``tool``: ``{"position", "tip", "tcp", "held", "width", "holder"}``, the scraper body's origin and
  blade tip, the hand's TCP (base frame, m), whether the hand holds the scraper (the grip weld of
  ``rig.py``'s grasp model; always with the flange mount), the gripper's width and the holder's place.
- ``rotate`` (``angle``, rad): the rig's turntable turns the vial.
- ``jam`` / ``unjam``: wedge the scraper in the vial so that no motion moves it / free it.

A reply with ``"error"`` is a refused request; nothing here retries.
"""

from __future__ import annotations

import json
import logging
import socket
import socketserver
import threading
from collections.abc import Callable
from typing import Any

logger = logging.getLogger(__name__)

Handler = Callable[[dict[str, Any]], dict[str, Any]]


class RigChannelError(ConnectionError):
    """The rig's side channel did not answer (the rig process is gone) or refused a request."""


class RigChannel:
    """The driver's end: one connection, one request at a time."""

    def __init__(self, host: str, port: int, timeout_s: float = 5.0) -> None:
        self.address = (host, port)
        self.timeout_s = timeout_s
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._reader: Any = None

    def _connect(self) -> None:
        try:
            self._sock = socket.create_connection(self.address, timeout=self.timeout_s)
        except OSError as err:
            raise RigChannelError(f"no rig side channel at {self.address[0]}:{self.address[1]}: {err}") from err
        self._reader = self._sock.makefile("r", encoding="utf-8")

    def request(self, cmd: str, **fields: Any) -> dict[str, Any]:
        with self._lock:
            if self._sock is None:
                self._connect()
            assert self._sock is not None
            try:
                self._sock.sendall((json.dumps({"cmd": cmd, **fields}) + "\n").encode())
                line = self._reader.readline()
            except OSError as err:
                self._drop()
                raise RigChannelError(f"rig side channel lost during {cmd!r}: {err}") from err
            if not line:
                self._drop()
                raise RigChannelError(f"rig side channel closed during {cmd!r}: is the rig process still running?")
        reply: dict[str, Any] = json.loads(line)
        if "error" in reply:
            raise RigChannelError(f"rig refused {cmd!r}: {reply['error']}")
        return reply

    def _drop(self) -> None:
        if self._sock is not None:
            self._sock.close()
        self._sock = None

    def close(self) -> None:
        with self._lock:
            self._drop()


class _Connection(socketserver.StreamRequestHandler):
    server: _ChannelServer

    def handle(self) -> None:
        for raw in self.rfile:
            try:
                request = json.loads(raw)
                reply = self.server.handler(request)
            except Exception as err:  # a bad request must not take the rig down
                logger.warning("side channel request %r refused: %s", raw[:200], err)
                reply = {"error": str(err)}
            self.wfile.write((json.dumps(reply) + "\n").encode())


class _ChannelServer(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, address: tuple[str, int], handler: Handler) -> None:
        self.handler = handler
        super().__init__(address, _Connection)


def serve_channel(host: str, port: int, handler: Handler) -> socketserver.ThreadingTCPServer:
    """Answer side-channel requests with ``handler`` in background threads; ``shutdown()`` stops it."""
    server = _ChannelServer((host, port), handler)
    threading.Thread(target=server.serve_forever, name="rig-side-channel", daemon=True).start()
    return server
