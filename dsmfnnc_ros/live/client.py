"""
A minimal client of the Foxglove WebSocket protocol (``foxglove.sdk.v1``), for checks without the app.

    python -m dsmfnnc_ros.live.client [ws://127.0.0.1:8765] [--topic /dsmfnnc_live/state] [--seconds 5]

prints the server's info, the channels it advertises, then for each topic asked: the messages per second received,
the latency from the log time (the publisher's send time) and the last message (JSON views as they are, CDR as its
size).  The tests of ``dsmfnnc-live`` speak the protocol through ``FoxgloveClient``.  Needs ``websockets``.
"""
from __future__ import annotations

import argparse
import json
import statistics
import struct
import threading
import time

SUBPROTOCOL = 'foxglove.sdk.v1'


def _wait(pred, timeout: float, what: str):
    end = time.monotonic() + timeout
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > end:
            raise TimeoutError(f'{what}: not within {timeout:g} s')
        time.sleep(0.02)


class FoxgloveClient:
    """
    A client of the server's protocol: a reader thread files the advertisements, the JSON replies and the frames.

    ``frames`` holds every message frame as (receipt time ns, subscription id, log time ns, payload).
    """

    def __init__(self, url: str):
        from websockets.sync.client import connect
        # entered as a context (websockets 17 warns about a bare connect()); close() leaves it
        self.ws = connect(url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=10).__enter__()
        self.info = json.loads(self.ws.recv(timeout=10))
        self.channels: dict[int, dict] = {}
        self.replies: list[dict] = []
        self.frames: list[tuple[int, int, int, bytes]] = []     # (receipt ns, subscription id, log ns, payload)
        self.subscriptions: dict[int, dict] = {}
        self.lock = threading.Lock()
        self.closed = False
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        from websockets.exceptions import ConnectionClosed
        try:
            while True:
                m = self.ws.recv()
                t = time.time_ns()
                with self.lock:
                    if isinstance(m, bytes):
                        if m[0] == 1:
                            sub_id, log_ns = struct.unpack_from('<IQ', m, 1)
                            self.frames.append((t, sub_id, log_ns, m[13:]))
                        continue
                    op = json.loads(m)
                    if op['op'] == 'advertise':
                        self.channels.update({c['id']: c for c in op['channels']})
                    elif op['op'] == 'unadvertise':
                        for cid in op['channelIds']:
                            self.channels.pop(cid, None)
                    else:
                        self.replies.append(op)
        except ConnectionClosed:
            self.closed = True

    def send(self, op: dict) -> None:
        self.ws.send(json.dumps(op))

    def channel(self, topic: str) -> dict | None:
        with self.lock:
            return next((c for c in self.channels.values() if c['topic'] == topic), None)

    def subscribe(self, *topics: str) -> dict[str, int]:
        """Subscribe to each topic (waiting for its advertisement); return {topic: subscription id}."""
        subs = []
        ids = {}
        for topic in topics:
            ch = _wait(lambda t=topic: self.channel(t), 15, f'{topic} advertised')
            sid = len(self.subscriptions) + 1
            self.subscriptions[sid] = ch
            subs.append({'id': sid, 'channelId': ch['id']})
            ids[topic] = sid
        self.send({'op': 'subscribe', 'subscriptions': subs})
        return ids

    def frames_of(self, sid: int) -> list[tuple[int, int, bytes]]:
        with self.lock:
            return [(t, log_ns, p) for t, s, log_ns, p in self.frames if s == sid]

    def reply(self, pred, timeout: float = 10.0, what: str = 'a reply') -> dict:
        def find():
            with self.lock:
                return next((r for r in self.replies if pred(r)), None)
        return _wait(find, timeout, what)

    def close(self) -> None:
        self.ws.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m dsmfnnc_ros.live.client', description=__doc__.strip().splitlines()[0])
    ap.add_argument('url', nargs='?', default='ws://127.0.0.1:8765')
    ap.add_argument('--topic', action='append', help='topic to subscribe to (repeat; default /dsmfnnc_live/state)')
    ap.add_argument('--seconds', type=float, default=5.0, help='how long to listen, s (default %(default)s)')
    a = ap.parse_args(argv)
    try:
        client = FoxgloveClient(a.url)
    except (OSError, TimeoutError) as exc:
        print(f'{a.url}: {exc}')
        return 2
    try:
        print(f"server {client.info.get('name')}: capabilities {', '.join(client.info.get('capabilities', []))}")
        time.sleep(0.5)
        for c in sorted(client.channels.values(), key=lambda c: c['topic']):
            print(f"  {c['topic']} ({c['encoding']}, {c['schemaName']})")
        try:
            ids = client.subscribe(*(a.topic or ['/dsmfnnc_live/state']))
        except TimeoutError as exc:
            print(exc)
            return 1
        time.sleep(a.seconds)
        for topic, sid in ids.items():
            frames = client.frames_of(sid)
            if not frames:
                print(f'{topic}: no message in {a.seconds:g} s')
                continue
            lat = [(t - log_ns) * 1e-6 for t, log_ns, _p in frames]
            last = frames[-1][2]
            shown = last.decode() if client.subscriptions[sid]['encoding'] == 'json' else f'{len(last)} bytes of CDR'
            print(f'{topic}: {len(frames) / a.seconds:.1f} msg/s, latency p50 {statistics.median(lat):.1f} ms; '
                  f'last: {shown}')
    finally:
        client.close()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
