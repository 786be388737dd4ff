"""A small Foxglove WebSocket protocol client (``websockets``), for tests and benchmarks.

``ros2 run ehss_live live_client --seconds 20`` (or ``python -m ehss_live.client``) connects with the
subprotocol ``foxglove.sdk.v1``, subscribes to every channel the server advertises (also those
advertised later) for the given time, and prints one JSON line
``{"live_client": {"channels": N, "messages": {topic: count}, "bytes": B, "seconds": S}}`` — a viewer
that takes everything, as Foxglove does with every panel open. Exit 1 (with the reason) when the
server cannot be reached.
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

SUBPROTOCOL = 'foxglove.sdk.v1'
OP_MESSAGE_DATA = 0x01
OP_SERVICE_RESPONSE = 0x03
OP_CALL_SERVICE = 0x02


class ServiceFailure(RuntimeError):
    """The server answered a service call with a failure; the text is its message."""


@dataclass
class Message:
    """One message data frame: topic, receive time [ns], payload bytes."""

    topic: str
    log_time: int
    data: bytes


class FoxgloveClient:
    """Speaks the Foxglove WebSocket protocol: server info, advertisements, subscriptions, services."""

    def __init__(self, url: str, timeout: float = 10.0) -> None:
        from websockets.sync.client import connect

        self._connect = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=timeout, max_size=None,
                                compression=None)
        self.ws = self._connect.__enter__()
        self.server_info: dict[str, Any] = {}
        self.channels: dict[int, dict[str, Any]] = {}
        self.services: dict[str, dict[str, Any]] = {}
        self.statuses: list[dict[str, Any]] = []
        self._subs: dict[int, int] = {}       # subscription id -> channel id
        self._next_sub = 1
        self._next_call = 1
        self._pending: list[Message] = []
        self._responses: dict[int, Any] = {}

    # ---- receiving ---------------------------------------------------------------------------------
    def _handle(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            self._handle_json(json.loads(frame))
        elif frame[0] == OP_MESSAGE_DATA:
            sub, t = struct.unpack_from('<IQ', frame, 1)
            ch = self.channels.get(self._subs.get(sub, -1))
            if ch is not None:
                self._pending.append(Message(ch['topic'], t, bytes(frame[13:])))
        elif frame[0] == OP_SERVICE_RESPONSE:
            _sid, call, n = struct.unpack_from('<III', frame, 1)
            self._responses[call] = bytes(frame[13 + n:])

    def _handle_json(self, msg: dict[str, Any]) -> None:
        op = msg.get('op')
        if op == 'serverInfo':
            self.server_info = msg
        elif op == 'advertise':
            for ch in msg['channels']:
                self.channels[ch['id']] = ch
        elif op == 'unadvertise':
            for cid in msg['channelIds']:
                self.channels.pop(cid, None)
        elif op == 'advertiseServices':
            for s in msg['services']:
                self.services[s['name']] = s
        elif op == 'serviceCallFailure':
            self._responses[msg['callId']] = ServiceFailure(msg.get('message', ''))
        elif op == 'status':
            self.statuses.append(msg)

    def pump(self, timeout: float) -> bool:
        """Receive one frame (up to ``timeout`` s); False when none came."""
        try:
            frame = self.ws.recv(timeout=max(0.0, timeout))
        except TimeoutError:
            return False
        self._handle(frame)
        return True

    def wait_for(self, predicate: Any, timeout: float) -> bool:
        """Receive frames until ``predicate()`` is true or ``timeout`` s pass."""
        end = time.monotonic() + timeout
        while not predicate():
            left = end - time.monotonic()
            if left <= 0:
                return bool(predicate())
            self.pump(min(left, 0.2))
        return True

    # ---- channels ---------------------------------------------------------------------------------
    def channel(self, topic: str) -> dict[str, Any] | None:
        return next((c for c in self.channels.values() if c['topic'] == topic), None)

    def wait_channels(self, topics: Iterable[str], timeout: float = 10.0) -> dict[str, dict[str, Any]]:
        """Wait until every topic is advertised; return topic -> channel (missing ones left out)."""
        topics = list(topics)
        self.wait_for(lambda: all(self.channel(t) for t in topics), timeout)
        return {t: c for t in topics if (c := self.channel(t)) is not None}

    def subscribe(self, channel_ids: Iterable[int]) -> None:
        """Subscribe to channels (ignores those already subscribed)."""
        have = set(self._subs.values())
        subs = []
        for cid in channel_ids:
            if cid in have:
                continue
            self._subs[self._next_sub] = cid
            subs.append({'id': self._next_sub, 'channelId': cid})
            self._next_sub += 1
        if subs:
            self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))

    def messages(self, duration: float) -> Iterator[Message]:
        """Messages of the subscribed channels received during the next ``duration`` seconds."""
        end = time.monotonic() + duration
        while True:
            while self._pending:
                yield self._pending.pop(0)
            left = end - time.monotonic()
            if left <= 0:
                return
            self.pump(min(left, 0.2))

    # ---- services ---------------------------------------------------------------------------------
    def call_service(self, name: str, request: dict[str, Any], timeout: float = 10.0) -> dict[str, Any]:
        """Call a JSON service; return its response, raise :class:`ServiceFailure` on failure."""
        if not self.wait_for(lambda: name in self.services, timeout):
            raise ServiceFailure(f'service {name} is not advertised')
        call = self._next_call
        self._next_call += 1
        enc = b'json'
        self.ws.send(struct.pack('<BIII', OP_CALL_SERVICE, self.services[name]['id'], call, len(enc)) + enc
                     + json.dumps(request).encode())
        if not self.wait_for(lambda: call in self._responses, timeout):
            raise ServiceFailure(f'service {name}: no answer within {timeout} s')
        res = self._responses.pop(call)
        if isinstance(res, Exception):
            raise res
        return json.loads(res.decode() or '{}')

    def close(self) -> None:
        self._connect.__exit__(None, None, None)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def take_everything(url: str, seconds: float, topics: list[str] | None = None,
                    connect_timeout: float = 10.0) -> dict[str, Any]:
    """Subscribe to every advertised channel (or ``topics``) for ``seconds``; return the counts."""
    counts: dict[str, int] = {}
    nbytes = 0
    with FoxgloveClient(url, timeout=connect_timeout) as c:
        c.wait_for(lambda: bool(c.server_info), connect_timeout)
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            c.subscribe(cid for cid, ch in c.channels.items() if topics is None or ch['topic'] in topics)
            for m in c.messages(min(left, 0.5)):
                counts[m.topic] = counts.get(m.topic, 0) + 1
                nbytes += len(m.data)
        return {'channels': len(c.channels), 'subscribed': len(c._subs), 'messages': counts,
                'bytes': nbytes, 'seconds': seconds}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='live_client', description=__doc__.split('\n\n')[0])
    p.add_argument('--url', default='ws://127.0.0.1:8765', help='server (default ws://127.0.0.1:8765)')
    p.add_argument('--seconds', type=float, default=10.0, help='how long to take messages [s]')
    p.add_argument('--topics', nargs='+', default=None, help='only these topics (default: every channel)')
    p.add_argument('--connect-timeout', type=float, default=10.0, help='[s]')
    args = p.parse_args(argv)
    from websockets.exceptions import WebSocketException

    try:
        out = take_everything(args.url, args.seconds, args.topics, args.connect_timeout)
    except (OSError, TimeoutError, WebSocketException) as exc:
        print(f'live_client: cannot reach {args.url}: {exc}', file=sys.stderr)
        return 1
    print(json.dumps({'live_client': out}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
