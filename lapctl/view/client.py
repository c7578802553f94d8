"""A minimal Foxglove WebSocket protocol client (subscribe-only), for tests and benchmarks.

Needs the ``websockets`` package (a test extra). Protocol: ``foxglove.sdk.v1`` (the SDK server's; ``foxglove.websocket.v1`` framing); the
server sends ``serverInfo`` and ``advertise`` (JSON text frames), the client ``subscribe``s,
the server sends binary ``MessageData`` frames (opcode 1, subscription id u32, log time u64
little-endian, payload).
"""

from __future__ import annotations

import json
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")  # the SDK server speaks the first


@dataclass
class Received:
    """Everything one client saw."""

    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)   # id -> advertisement
    messages: dict[str, list[tuple[float, int, bytes]]] = field(default_factory=dict)
    # topic -> [(receive time monotonic s, log time ns, payload)]
    other: list[dict[str, Any]] = field(default_factory=list)


class ViewClient:
    """Connects to ``url``, subscribes to every advertised channel, records what arrives; on a
    thread (:meth:`start`, :meth:`stop`)."""

    def __init__(self, url: str, topics: set[str] | None = None) -> None:
        self.url = url
        self.topics = topics
        self.rx = Received()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self._lock = threading.Lock()

    def start(self) -> ViewClient:
        self._thread = threading.Thread(target=self._run, name="view-client", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> Received:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        return self.rx

    def snapshot(self) -> dict[str, int]:
        """Messages received so far per topic."""
        with self._lock:
            return {t: len(v) for t, v in self.rx.messages.items()}

    def _run(self) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect
        from websockets.typing import Subprotocol

        try:
            with connect(self.url, subprotocols=[Subprotocol(p) for p in SUBPROTOCOLS], open_timeout=10,
                         max_size=None) as ws:
                subs: dict[int, str] = {}
                next_id = 1
                while not self._stop.is_set():
                    try:
                        frame = ws.recv(timeout=0.2)
                    except TimeoutError:
                        continue
                    except ConnectionClosed:
                        return
                    if isinstance(frame, bytes):
                        if frame[0] == 1 and len(frame) >= 13:
                            sid, t_ns = struct.unpack_from("<IQ", frame, 1)
                            topic = subs.get(sid)
                            if topic is not None:
                                with self._lock:
                                    self.rx.messages.setdefault(topic, []).append(
                                        (time.monotonic(), t_ns, frame[13:]))
                        continue
                    msg = json.loads(frame)
                    op = msg.get("op")
                    if op == "serverInfo":
                        self.rx.server_info = msg
                    elif op == "advertise":
                        new = []
                        for ch in msg.get("channels", []):
                            self.rx.channels[int(ch["id"])] = ch
                            if self.topics is None or ch["topic"] in self.topics:
                                subs[next_id] = ch["topic"]
                                new.append({"id": next_id, "channelId": int(ch["id"])})
                                next_id += 1
                        if new:
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                    else:
                        self.rx.other.append(msg)
        except BaseException as e:  # reported to the caller
            self.error = e


__all__ = ["SUBPROTOCOLS", "Received", "ViewClient"]
