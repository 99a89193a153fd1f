"""Bus benchmark: image and estimate latency, and a long run's published vs logged counts.

    python -m bench.bus --json OUT [--quick]

1. Image latency driver -> planner-side receiver of `camera/image` for 640x480 JPEG at 10 Hz while the
   receiver does what the planner does with an image (decode it, extract SIFT features on its node's
   worker thread), measured in the receiver's Zenoh callback (receive time minus the publish stamp
   carried in the attachment; one clock, one machine). Two run modes with the same code: nodes as
   separate processes over tcp/127.0.0.1, and all nodes in one process (the GIL contention GOTCHAS
   warns about is the peer figure).
2. Measurement -> estimate latency: a publisher sends odometry measurements at 20 Hz, the estimator
   node (iSAM2) publishes the pose estimate; latency = estimate received - measurement stamp.
3. The live Foxglove server's cost: image latency p50 with the server (and a client) minus without
   (`bench.live`; target < 1 ms).
4. A run at 30 Hz images (60 s; 10 s with --quick) with driver, receiver, estimator, recorder and a
   measurement source at 10 Hz, all separate processes: per-topic published vs logged counts,
   `measurement_loss` (published measurements missing from the estimator or the log; must be 0) and
   `image_drops` (images published but not logged).
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing as mp
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench.results import command_line, headline, write_result

log = logging.getLogger("bench.bus")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pct(v, q) -> float | None:
    return round(float(np.percentile(v, q)), 3) if len(v) else None


# ---------------------------------------------------------------- roles
def _frames(n: int = 12):
    """Pre-rendered 640x480 views (JPEG-encoded once) so the driver's cost is publishing, not rendering."""
    from service.messages import ImageFormat, encode_image
    from service.nodes.driver import make_sim_robot

    robot = make_sim_robot("small", "ideal", 0)
    frames = []
    x0, y0, th0 = robot.true_pose
    for i in range(n):
        img = robot.render_at((x0, y0, th0 + i * 2 * np.pi / n))
        frames.append(encode_image(img, ImageFormat.JPEG, 90))
    return robot, frames


def role_driver(bus, p, go, stop) -> dict:
    from service.messages import CameraImage, CameraInfo, ImageFormat, TargetRegistration, encode_image

    node = bus.node("driver")
    robot, frames = _frames()
    img_pub, info_pub, tgt_pub = node.publisher("camera/image"), node.publisher("camera/info"), \
        node.publisher("targets/image")
    go.wait()
    base = dict(node.counters.published)
    info_pub.send(CameraInfo, camera_id="cam0", **CameraInfo.camera_fields(robot.camera))
    for tid, img in sorted(robot.target_images().items()):
        tgt_pub.send(TargetRegistration, target_id=int(tid), format=ImageFormat.PNG, width_px=img.shape[1],
                     height_px=img.shape[0], data=encode_image(img))
    time.sleep(1.0)  # the registrations are through before the clock starts
    period, t0, n = 1.0 / p["rate_hz"], time.perf_counter(), 0
    while time.perf_counter() - t0 < p["duration_s"] and not stop.is_set():
        img_pub.send(CameraImage, camera_id="cam0", pose_index=0, command_id=0, format=ImageFormat.JPEG,
                     width_px=640, height_px=480, data=frames[n % len(frames)])
        n += 1
        time.sleep(max(0.0, n * period - (time.perf_counter() - t0)))
    return {"published": _since(node, base)}


def _since(node, base: dict) -> dict:
    """Messages published since the measurement window opened (startup status messages race the
    recorder's subscription across processes, so they are not part of the logged == published check)."""
    return {k: v - base.get(k, 0) for k, v in node.counters.published.items() if v - base.get(k, 0) > 0}


def role_receiver(bus, p, go, stop) -> dict:
    """The planner's side of `camera/image`: each image decoded and its SIFT features extracted on the
    node's worker (images arrive through the bounded lossy queue: the oldest waiting one is dropped)."""
    from frontend.features import extract
    from service.messages import CameraImage

    node = bus.node("planner")
    processed = [0]

    def on_image(key, img) -> None:
        extract(img.to_array())
        processed[0] += 1

    node.subscribe("camera/image", on_image, CameraImage, track_latency=True)
    go.wait()
    base = dict(node.counters.published)
    stop.wait()
    time.sleep(0.3)
    lat = [v for vs in node.latencies_ms.values() for v in vs]
    return {"latencies_ms": lat, "received": node.counters.received, "dropped": node.counters.dropped,
            "processed": processed[0], "missing": node.counters.missing, "published": _since(node, base)}


def role_estimator(bus, p, go, stop) -> dict:
    from service.nodes.estimator import EstimatorNode

    est = EstimatorNode(bus.node("estimator"), measurement_sources=("bench",))
    go.wait()
    base = dict(est.node.counters.published)
    stop.wait()
    time.sleep(0.5)
    est.node.drain(5)
    out = {"applied": len(est.applied), "published": _since(est.node, base),
           "rejected": est.node.counters.rejected_total}
    est.close()
    return out


def role_recorder(bus, p, go, stop) -> dict:
    from service.nodes.recorder import RecorderNode

    rec = RecorderNode(bus.node("recorder"), p["log"], flush_period_s=0.5)
    stop.wait()
    time.sleep(1.0)
    out = {"dropped": rec.node.counters.dropped}
    rec.close()
    return out


def role_source(bus, p, go, stop) -> dict:
    """The planner's side: odometry measurements at rate_hz; measures measurement -> estimate latency."""
    from factors import measurements as fm
    from service.messages import MeasurementMsg, PoseEstimate, now_ns

    node = bus.node("source")
    lat: list[float] = []
    node.subscribe("estimate/pose", lambda k, e: lat.append((now_ns() - e.source_stamp_ns) / 1e6)
                   if e.source_stamp_ns else None, PoseEstimate)
    pub = node.publisher("meas/bench")
    go.wait()
    base = dict(node.counters.published)
    time.sleep(1.0)
    cov = np.diag([1e-6, 1e-6, 1e-7])
    pub.send(MeasurementMsg, pose_index=0, measurement=fm.PoseCoincidence(fm.robot(0), fm.REFERENCE, 0, 0, 0, cov))
    period, t0, k = 1.0 / p["meas_hz"], time.perf_counter(), 0
    while time.perf_counter() - t0 < p["duration_s"] and not stop.is_set():
        beta = 0.3 if k % 5 == 0 else 0.0
        pub.send(MeasurementMsg, pose_index=k,
                 measurement=fm.OdometryStep(fm.robot(k), fm.robot(k + 1), beta, 0.1, 0.01, 0.01))
        k += 1
        time.sleep(max(0.0, k * period - (time.perf_counter() - t0)))
    time.sleep(1.0)
    return {"published": _since(node, base), "estimate_latencies_ms": lat[1:]}


ROLES = {"driver": role_driver, "receiver": role_receiver, "estimator": role_estimator, "recorder": role_recorder,
         "source": role_source}


def _proc_main(role, bus_settings, p, go, stop, ready, outq):
    logging.basicConfig(level=logging.WARNING)
    from service.bus import Bus
    from service.config import BusSettings

    bus = Bus("r1", BusSettings(**bus_settings))
    try:
        ready.set()
        outq.put((role, ROLES[role](bus, p, go, stop)))
    except Exception as e:  # report instead of hanging the bench
        outq.put((role, {"error": f"{type(e).__name__}: {e}"}))
    finally:
        bus.close()


def run_scenario(roles: list[str], params: dict, mode: str, duration_s: float) -> dict[str, dict]:
    """Run `roles` for `duration_s` in `mode` ("processes" or "single"); returns role -> result dict."""
    params = {**params, "duration_s": duration_s}
    if mode == "single":
        from service.bus import Bus

        bus = Bus("r1")
        go, stop = threading.Event(), threading.Event()
        results: dict[str, dict] = {}
        threads = [threading.Thread(target=lambda r=r: results.__setitem__(r, ROLES[r](bus, params, go, stop)),
                                    daemon=True) for r in roles]
        for t in threads:
            t.start()
        time.sleep(3.0)  # nodes up and subscribed (the driver pre-renders)
        results["_go_ns"] = time.time_ns()
        go.set()
        time.sleep(duration_s + 2.5)
        stop.set()
        for t in threads:
            t.join(30)
        bus.close()
        return results
    ctx = mp.get_context("spawn")
    hub = f"tcp/127.0.0.1:{free_port()}"
    go, stop, outq = ctx.Event(), ctx.Event(), ctx.Queue()
    procs = []
    for i, r in enumerate(roles):
        bs = {"listen": [hub] if i == 0 else ["tcp/127.0.0.1:0"], "connect": [] if i == 0 else [hub]}
        ready = ctx.Event()
        pr = ctx.Process(target=_proc_main, args=(r, bs, params, go, stop, ready, outq), name=f"bench-{r}")
        pr.start()
        procs.append((pr, ready))
    for _pr, ready in procs:
        ready.wait(60)
    time.sleep(4.0)  # links up, subscriptions propagated, frames rendered
    results: dict = {"_go_ns": time.time_ns()}
    go.set()
    time.sleep(duration_s + 2.5)
    stop.set()
    for _ in roles:
        r, res = outq.get(timeout=60)
        results[r] = res
    for pr, _ in procs:
        pr.join(15)
        if pr.is_alive():
            pr.terminate()
    return results


def mission_compare(world: str, seed: int, tmp: str) -> dict:
    """The same mission three ways: in-process `LocalMissionContext` (the peer: no bus), over the bus in one
    process, over the bus with one process per node. Same seed: the graphs must agree."""
    from service.config import ServiceConfig
    from service.mission.local_context import LocalMissionContext
    from service.mission.mission import MissionConfig, run_mission
    from service.nodes.driver import make_sim_robot
    from service.nodes.runner import run_all, run_multiprocess

    out: dict = {}
    t0 = time.perf_counter()
    res = run_mission(LocalMissionContext(make_sim_robot(world, "ideal", seed)), MissionConfig(seed=seed))
    out["mission_wall_s_local"] = round(time.perf_counter() - t0, 1)
    graphs = {"local": res.graph.to_dict() if res.graph is not None else None}
    cfg = ServiceConfig(log_dir=tmp).with_overrides(**{"sim.world": world, "sim.seed": seed})
    t0 = time.perf_counter()
    one = run_all(cfg, mission="full", run_dir=Path(tmp) / "single", report=False)
    out["mission_wall_s_bus_single"] = round(time.perf_counter() - t0, 1)
    graphs["bus_single"] = one.summary.get("graph")
    t0 = time.perf_counter()
    mp_sum = run_multiprocess(cfg, mission="full", hub=f"tcp/127.0.0.1:{free_port()}", run_dir=Path(tmp) / "mp")
    out["mission_wall_s_bus_processes"] = round(time.perf_counter() - t0, 1)
    graphs["bus_processes"] = mp_sum.get("graph")

    def flat(g):
        if not g:
            return np.zeros(0)
        return np.array([v for n in g["nodes"] for v in (n["x_m"], n["y_m"], n["theta_rad"])])

    ref = flat(graphs["local"])
    for k in ("bus_single", "bus_processes"):
        f = flat(graphs[k])
        out[f"graph_max_diff_{k}_vs_local"] = float(np.max(np.abs(f - ref))) if f.shape == ref.shape and len(f) \
            else None
    out["mission_bus_over_local_wall"] = round(out["mission_wall_s_bus_single"] / out["mission_wall_s_local"], 2)
    out["mission_targets"] = [len(g["nodes"]) if g else 0 for g in graphs.values()]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--quick", action="store_true", help="short runs (CI smoke)")
    ap.add_argument("--mission", metavar="WORLD", help="also run the full mission on WORLD locally, over the bus "
                    "in one process and with one process per node (minutes), and compare the graphs")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    lat_s, est_s, run_s = (8.0, 5.0, 10.0) if args.quick else (20.0, 10.0, 60.0)
    out: dict = {"quick": args.quick}

    # 1. image latency while the receiver extracts features
    for mode in ("processes", "single"):
        res = run_scenario(["receiver", "driver"], {"rate_hz": 10.0}, mode, lat_s)
        rx = res["receiver"]
        if "error" in rx or "error" in res["driver"]:
            raise SystemExit(f"image latency ({mode}) failed: {rx.get('error') or res['driver'].get('error')}")
        lat = rx["latencies_ms"]
        out[f"image_latency_ms_p50_{mode}"] = pct(lat, 50)
        out[f"image_latency_ms_p99_{mode}"] = pct(lat, 99)
        out[f"images_processed_{mode}"] = rx["processed"]
        out[f"images_received_{mode}"] = rx["received"]
        print(f"image latency [{mode:9s}] p50 {pct(lat, 50)} ms  p99 {pct(lat, 99)} ms  "
              f"({rx['received']} received, {rx['processed']} with features extracted, {rx['dropped']} skipped)")
    out["image_latency_ms_p50"] = out["image_latency_ms_p50_processes"]
    out["image_latency_ms_p99"] = out["image_latency_ms_p99_processes"]
    if out["image_latency_ms_p50_single"]:
        out["image_latency_single_over_processes"] = round(out["image_latency_ms_p50_single"]
                                                           / out["image_latency_ms_p50"], 2)

    # 2. measurement -> estimate
    for mode in ("processes", "single"):
        res = run_scenario(["estimator", "source"], {"meas_hz": 20.0}, mode, est_s)
        lat = res["source"].get("estimate_latencies_ms", [])
        out[f"estimate_latency_ms_p50_{mode}"] = pct(lat, 50)
        out[f"estimate_latency_ms_p99_{mode}"] = pct(lat, 99)
        print(f"measurement -> estimate [{mode:9s}] p50 {pct(lat, 50)} ms  p99 {pct(lat, 99)} ms  "
              f"({len(lat)} estimates)")
    out["estimate_latency_ms_p50"] = out["estimate_latency_ms_p50_processes"]

    # 3. the live Foxglove server's cost on the image path (one process; with and without a client)
    from bench.live import run_case

    frames = _frames(8)[1]
    n_live = 50 if args.quick else 200
    base = run_case(frames, n_live, 10.0, live=False, client=False)
    for name, client in (("live_server", False), ("live_server_client", True)):
        r = run_case(frames, n_live, 10.0, live=True, client=client)
        out[f"{name}_added_latency_ms_p50"] = round(r["latency_ms_p50"] - base["latency_ms_p50"], 3)

    # 3. long run at 30 Hz, every node its own process, everything logged
    from service.mcap_log import read_log

    with tempfile.TemporaryDirectory() as tmp:
        logp = str(Path(tmp) / "run.mcap")
        res = run_scenario(["recorder", "estimator", "receiver", "driver", "source"],
                           {"rate_hz": 30.0, "meas_hz": 10.0, "log": logp}, "processes", run_s)
        for r, v in res.items():
            if isinstance(v, dict) and "error" in v:
                raise SystemExit(f"run role {r} failed: {v['error']}")
        contents = read_log(logp)
    published: dict[str, int] = {}
    for r in ("driver", "source", "estimator", "receiver"):
        for k, v in res[r].get("published", {}).items():
            published[k] = published.get(k, 0) + v
    t_go = res["_go_ns"]
    logged: dict[str, int] = {}
    for rec in contents.records:
        if rec.log_time_ns >= t_go:
            logged[rec.topic] = logged.get(rec.topic, 0) + 1
    meas_key = "visnav/r1/meas/bench"
    applied_meas = res["estimator"]["applied"]
    loss = max(published.get(meas_key, 0) - logged.get(meas_key, 0), published.get(meas_key, 0) - applied_meas)
    img_key = "visnav/r1/camera/image"
    out.update({
        "run_s": run_s, "image_rate_hz": 30.0,
        "published": published, "logged": {k: logged.get(k, 0) for k in published},
        "measurement_loss": int(loss),
        "image_drops": int(published.get(img_key, 0) - logged.get(img_key, 0)),
        "receiver_images_processed": res["receiver"]["processed"],
        "non_image_topics_logged_equal_published": all(logged.get(k, 0) == v for k, v in published.items()
                                                       if k != img_key),
        "log_truncated": contents.truncated,
    })
    print(f"{run_s:.0f} s run at 30 Hz: per topic published / logged")
    for k, v in sorted(published.items()):
        print(f"  {k:40s} {v:6d} / {logged.get(k, 0):6d}")
    print(f"measurement_loss {out['measurement_loss']}  image_drops {out['image_drops']}  "
          f"(receiver extracted features of {res['receiver']['processed']} of {published.get(img_key, 0)} images)")
    if args.mission:
        with tempfile.TemporaryDirectory() as tmp:
            mc = mission_compare(args.mission, args.seed, tmp)
        out.update(mc)
        print(f"mission on {args.mission} seed {args.seed}: wall local {mc['mission_wall_s_local']} s, bus one process "
              f"{mc['mission_wall_s_bus_single']} s (x{mc['mission_bus_over_local_wall']}), bus processes "
              f"{mc['mission_wall_s_bus_processes']} s; target poses max |bus - local|: "
              f"{mc['graph_max_diff_bus_single_vs_local']} / {mc['graph_max_diff_bus_processes_vs_local']}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
        figures = {k: out[k] for k in (
            "image_latency_ms_p50_processes", "image_latency_ms_p99_processes", "image_latency_ms_p50_single",
            "image_latency_ms_p99_single", "estimate_latency_ms_p50_processes", "estimate_latency_ms_p50_single",
            "run_s", "measurement_loss", "image_drops", "non_image_topics_logged_equal_published",
            "live_server_added_latency_ms_p50", "live_server_client_added_latency_ms_p50")}
        write_result("bus", command_line("bus"), figures, headline(
            figure="image latency p50, one process per node", unit="ms", ours=out["image_latency_ms_p50"],
            peer_name="all nodes in one process", peer=out["image_latency_ms_p50_single"], target="ours <= 5 ms"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
