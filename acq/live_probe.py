"""A minimal Foxglove WebSocket client, written from the protocol spec, for the live view's tests and
benchmark: it subscribes to every advertised channel and keeps what arrives.

It needs ``websockets`` (the ``dev`` extra). Protocol: subprotocol ``foxglove.sdk.v1`` (or the older
``foxglove.websocket.v1``); the server sends ``serverInfo`` and ``advertise`` (JSON text), the client
sends ``subscribe``; data arrives as binary ``messageData``: opcode 1, subscription id (uint32 LE), log
time (uint64 LE, ns), payload.

Usage (a client in its own process, e.g. beside a benchmark)::

    python -m acq.live_probe PORT [--seconds S] [--churn]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import struct
import threading
from dataclasses import dataclass, field

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 1


@dataclass
class Received:
    """What a probe saw: the advertised channels by topic, and per topic the (log time, payload) pairs."""

    channels: dict[str, dict] = field(default_factory=dict)
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    connections: int = 0


async def _session(url: str, stop: threading.Event, got: Received, linger_s: float | None) -> None:
    import websockets

    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        got.connections += 1
        by_sub: dict[int, str] = {}
        closer = asyncio.ensure_future(_close_when(ws, stop, linger_s))
        async for raw in ws:  # ends when the closer closes the connection (or the server does)
            if isinstance(raw, bytes):
                if raw[0] == MESSAGE_DATA:
                    sub, t_ns = struct.unpack_from("<IQ", raw, 1)
                    got.messages.setdefault(by_sub[sub], []).append((t_ns, raw[13:]))
                continue
            msg = json.loads(raw)
            if msg.get("op") == "advertise":
                subs = []
                for ch in msg["channels"]:
                    got.channels[ch["topic"]] = ch
                    by_sub[ch["id"]] = ch["topic"]
                    subs.append({"id": ch["id"], "channelId": ch["id"]})
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        closer.cancel()


async def _close_when(ws, stop: threading.Event, linger_s: float | None) -> None:
    """Close ``ws`` once ``stop`` is set or after ``linger_s`` (checked every 50 ms)."""
    loop = asyncio.get_running_loop()
    t_end = None if linger_s is None else loop.time() + linger_s
    while not stop.is_set() and (t_end is None or loop.time() < t_end):
        await asyncio.sleep(0.05)
    await ws.close()


class Probe:
    """A client on its own thread: ``start()``, then ``stop()`` returns :class:`Received`.

    Parameters
    ----------
    port : int
        The live view's port (on 127.0.0.1).
    churn_s : float, optional
        Disconnect after this long and connect again, until stopped (None: one connection).
    """

    def __init__(self, port: int, host: str = "127.0.0.1", churn_s: float | None = None) -> None:
        self.url, self.churn_s = f"ws://{host}:{port}", churn_s
        self.got = Received()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="live-probe", daemon=True)
        self.error: BaseException | None = None

    def start(self) -> "Probe":
        self._thread.start()
        return self

    def connected(self, timeout_s: float = 10.0) -> bool:
        """Wait until the probe has subscribed once (the server advertised)."""
        ok = threading.Event()

        def poll():
            while not self._stop.is_set() and not self.got.channels:
                self._stop.wait(0.01)
            ok.set()

        threading.Thread(target=poll, daemon=True).start()
        return ok.wait(timeout_s) and bool(self.got.channels)

    def stop(self) -> Received:
        self._stop.set()
        self._thread.join(10)
        if self.error is not None:
            raise self.error
        return self.got

    def _run(self) -> None:
        from websockets.exceptions import WebSocketException

        try:
            while not self._stop.is_set():
                try:
                    asyncio.run(_session(self.url, self._stop, self.got, self.churn_s))
                except (WebSocketException, OSError):  # the server went away (mid-session or mid-handshake)
                    if self.churn_s is None:
                        return
                    self._stop.wait(self.churn_s)
                    continue
                if self.churn_s is None:  # one connection: the server closed it, or stop() did
                    return
        except BaseException as exc:  # noqa: BLE001 - raised by stop(), in the caller's thread
            self.error = exc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("port", type=int)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--churn", type=float, default=None, help="reconnect every this many seconds")
    a = ap.parse_args()
    probe = Probe(a.port, churn_s=a.churn).start()
    threading.Event().wait(a.seconds)
    got = probe.stop()
    print(json.dumps({"connections": got.connections, **{t: len(m) for t, m in got.messages.items()}}))


if __name__ == "__main__":
    main()
