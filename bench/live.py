"""Live Foxglove server cost on the image path.

    python -m bench.live [--json OUT] [--n 200] [--rate-hz 10]

One process, one embedded bus: a driver-like publisher sends 640x480 JPEG camera images (pre-rendered
views of the small world) at `--rate-hz`; a subscriber node measures latency (receive time in the
Zenoh callback minus the publish stamp). Three cases: no live server; the live server attached (a
`service.live.server.LiveServer` forwarding every bus message) with no client; and with a Foxglove
WebSocket client subscribed to the image channel (every image actually sent). Reported per case: p50
and p90 of the publish call (`TypedPublisher.send`: encode and put) and of the latency, in ms. The
target is the live server adding < 1 ms at p50.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np

from bench.results import command_line, headline, write_result


def _frames(n: int = 8) -> list[bytes]:
    """The bus benchmark's pre-rendered JPEG views (`bench.bus._frames`), `n` of them."""
    from bench.bus import _frames as bus_frames

    return bus_frames(n)[1]


def _client(port: int, stop: threading.Event, got: list) -> None:
    """A Foxglove client subscribed to the image channel; counts the frames it receives."""
    from websockets.sync.client import connect

    with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
        subscribed = False
        while not stop.is_set():
            try:
                msg = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            if isinstance(msg, str):
                op = json.loads(msg)
                if op["op"] == "advertise" and not subscribed:
                    for c in op["channels"]:
                        if c["topic"].endswith("/camera/image"):
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": c["id"]}]}))
                            subscribed = True
            elif msg[0] == 0x01:
                got.append(len(msg))


def run_case(frames: list[bytes], n: int, rate_hz: float, live: bool, client: bool) -> dict:
    from service.bus import Bus
    from service.config import BusSettings
    from service.live.server import LiveServer
    from service.messages import CameraImage, ImageFormat

    bus = Bus("bench", BusSettings())
    server = LiveServer("127.0.0.1", 0, robot_id="bench") if live else None
    stop, got = threading.Event(), []
    th = None
    try:
        if server is not None:
            server.attach(bus.node("live"))
        rx = bus.node("planner")
        rx.subscribe("camera/image", lambda k, m: None, CameraImage, track_latency=True)
        pub = bus.node("driver").publisher("camera/image")
        send = lambda i: pub.send(CameraImage, camera_id="cam0", pose_index=0, command_id=0,
                                  format=ImageFormat.JPEG, width_px=640, height_px=480, data=frames[i % len(frames)])
        send(0)  # the image channel exists before a client subscribes
        if client:
            th = threading.Thread(target=_client, args=(server.port, stop, got), daemon=True)
            th.start()
        time.sleep(1.0)
        rx.latencies_ms.clear()
        pub_ms = []
        period, t0 = 1.0 / rate_hz, time.perf_counter()
        for i in range(n):
            a = time.perf_counter()
            send(i)
            pub_ms.append((time.perf_counter() - a) * 1e3)
            time.sleep(max(0.0, (i + 1) * period - (time.perf_counter() - t0)))
        time.sleep(0.5)
        lat = [v for vs in rx.latencies_ms.values() for v in vs]
    finally:
        stop.set()
        if th is not None:
            th.join(2)
        if server is not None:
            server.close()
        bus.close()
    r = lambda v, q: round(float(np.percentile(v, q)), 3) if len(v) else None
    return {"images": n, "publish_ms_p50": r(pub_ms, 50), "publish_ms_p90": r(pub_ms, 90),
            "latency_ms_p50": r(lat, 50), "latency_ms_p90": r(lat, 90), "received": len(lat),
            "client_frames": len(got) if client else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--rate-hz", type=float, default=10.0)
    a = ap.parse_args()
    frames = _frames()
    out = {"image_bytes_median": int(np.median([len(f) for f in frames]))}
    for name, live, client in (("no_live_server", False, False), ("live_server", True, False),
                               ("live_server_client", True, True)):
        out[name] = run_case(frames, a.n, a.rate_hz, live, client)
    base = out["no_live_server"]
    for name in ("live_server", "live_server_client"):
        for k in ("publish_ms_p50", "latency_ms_p50"):
            out[name][f"added_{k}"] = round(out[name][k] - base[k], 3)
    text = json.dumps(out, indent=2)
    print(text)
    if a.json:
        Path(a.json).write_text(text)
    figures = {f"{name}_{k}": v for name in ("no_live_server", "live_server", "live_server_client")
               for k, v in out[name].items() if isinstance(v, (int, float))}
    write_result("live", command_line("live"), figures, headline(
        figure="image latency p50 with the live Foxglove server and a client", unit="ms",
        ours=out["live_server_client"]["latency_ms_p50"], peer_name="no live server",
        peer=base["latency_ms_p50"], target="added <= 1 ms"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
