#!/usr/bin/env python3
"""Benchmark the live carver: 8 cameras, 640x480 rgb8 at 30 Hz from a second node in the same process.

Prints sustained output rate, drops, stamp-to-publish latency (median, p99) and the node's time per
frame set split into conversion, silhouettes, carving, colouring and message building. With
--scaleout it also runs the distributed layout (a silhouette_node per camera publishing masks and a
quarter-size colour image, PNG and JPEG compressed, the carver on mask_topic) and prints the bytes
per frame set that cross the network in each layout. Run by hand:
`python benchmarks/bench_node.py [--seconds 10] [--scaleout]`.

--cross-process runs it as users do: the cameras (cameras_process.py: rgb8 images and mono8 masks,
reliable unless --publisher-reliability says otherwise) and `carver_node` (silhouettes: mask_topic)
in processes of their own, localhost only, in a domain of their own; it prints sets in and out, drops
by cause, stamp-to-cloud latency (median, p99) and the node's time per set, for each --node-qos given.
With --silhouette-nodes the scale-out layout runs that way too: one `silhouette_node` process per
camera (background subtraction, the mask and a --colour-scale colour image out), the carver on those,
and the CPU share of every process while the cameras stream. --size renders the capture at WxH
(`--cameras 16 --size 1280x720`: the studio case).
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
import yaml  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import CompressedImage, Image, PointCloud2  # noqa: E402

from voxel_carving_ros.capture import Capture  # noqa: E402
from voxel_carving_ros.ros.carver_node import CarverNode  # noqa: E402
from voxel_carving_ros.ros.convert import rgb_to_image_msg  # noqa: E402
from voxel_carving_ros.ros.silhouette_node import SilhouetteNode  # noqa: E402
from voxel_carving_ros.synth import synthesize  # noqa: E402


class CameraRig(Node):
    """Publishes pre-built frames of a capture on every camera at `rate` Hz, stamped now."""

    def __init__(self, cap: Capture, rate: float, context):
        super().__init__("camera_rig", context=context)
        self.pubs = [self.create_publisher(Image, f"/{c}/image_raw", qos_profile_sensor_data) for c in cap.rig.names]
        self.frames = [[rgb_to_image_msg(cap.image(c, f)) for c in cap.rig.names] for f in cap.frames]
        self.bytes_per_set = sum(len(serialize_message(m)) for m in self.frames[0])
        self.n = 0
        self.create_timer(1.0 / rate, self.tick)

    def tick(self):
        stamp = self.get_clock().now().to_msg()
        for pub, msg in zip(self.pubs, self.frames[self.n % len(self.frames)]):
            msg.header.stamp = stamp
            pub.publish(msg)
        self.n += 1


def run(cap_dir: Path, seconds: float, rate: float, scaleout: bool, resolution: int) -> dict:
    cap = Capture(cap_dir)
    ctx = Context()
    rclpy.init(context=ctx)
    ex = SingleThreadedExecutor(context=ctx) if os.environ.get("BENCH_EXECUTOR", "single") == "single" \
        else MultiThreadedExecutor(num_threads=3, context=ctx)
    nodes = [CameraRig(cap, rate, ctx)]
    net_bytes = []
    rig_file = cap_dir / "rig.yaml"
    params = {"resolution": resolution, "background_dir": str(cap_dir / "background"), "silhouettes": "background"}
    if scaleout:
        rig = yaml.safe_load(rig_file.read_text())
        for c in rig["cameras"]:
            c["mask_topic"], c["image_topic"] = f"/{c['name']}/mask", f"/sil_{c['name']}/colour"
        rig_file = cap_dir / "rig_scaleout.yaml"
        rig_file.write_text(yaml.safe_dump(rig))
        params.update(silhouettes="mask_topic", mask_transport="compressed", image_transport="compressed")
        for c in cap.rig.names:
            nodes.append(SilhouetteNode(f"sil_{c}", context=ctx, parameter_overrides=[
                Parameter("rig_file", value=str(cap_dir / "rig.yaml")), Parameter("camera", value=c),
                Parameter("background_dir", value=str(cap_dir / "background")),
                Parameter("colour_scale", value=0.25)]))
        probe = Node("probe", context=ctx)
        probe.create_subscription(CompressedImage, "/cam0/mask/compressed",
                                  lambda m: net_bytes.append(("mask", len(serialize_message(m)))),
                                  qos_profile_sensor_data)
        probe.create_subscription(CompressedImage, "/sil_cam0/colour/compressed",
                                  lambda m: net_bytes.append(("colour", len(serialize_message(m)))),
                                  qos_profile_sensor_data)
        nodes.append(probe)
    carver = CarverNode(context=ctx, parameter_overrides=[Parameter("rig_file", value=str(rig_file))] +
                        [Parameter(k, value=v) for k, v in params.items()])
    nodes.append(carver)
    outputs = []
    sink = Node("sink", context=ctx)
    sink.create_subscription(PointCloud2, "/voxel_carver/occupancy", lambda m: outputs.append(time.monotonic()), 10)
    nodes.append(sink)
    for n in nodes:
        ex.add_node(n)
    end = time.monotonic() + 1.5  # warm-up: discovery, first sets
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)
    for k in carver.timing.values():
        k.clear()
    sets0, out0, pub0 = carver.sync.sets_emitted, len(outputs), nodes[0].n
    drops0 = dict(carver.drops)
    cpu0, t0 = time.process_time(), time.monotonic()
    while time.monotonic() < t0 + seconds:
        ex.spin_once(timeout_sec=0.01)
    wall, cpu = time.monotonic() - t0, time.process_time() - cpu0
    res = {
        "published_sets": nodes[0].n - pub0, "sets": carver.sync.sets_emitted - sets0, "outputs": len(outputs) - out0,
        "wall": wall, "cpu": cpu, "drops": {k: v - drops0.get(k, 0) for k, v in carver.drops.items()},
        "sync_drops": {c: dict(s.drops) for c, s in carver.sync.stats.items() if s.drops},
        "timing": {k: v.summary() for k, v in carver.timing.items()},
        "raw_bytes_per_set": nodes[0].bytes_per_set, "net": net_bytes,
    }
    ex.shutdown()
    for n in nodes:
        n.destroy_node()
    rclpy.shutdown(context=ctx)
    return res


def report(name: str, r: dict, n_cams: int) -> None:
    ms = {k: 1e3 * v["median"] for k, v in r["timing"].items()}
    handling = ms["convert"] + ms["messages"]
    print(f"\n[{name}] {r['published_sets']} sets published in {r['wall']:.1f} s "
          f"({r['published_sets'] / r['wall']:.1f} Hz), {r['sets']} synchronised, {r['outputs']} clouds out "
          f"({r['outputs'] / r['wall']:.1f} Hz); process CPU {100 * r['cpu'] / r['wall']:.0f} % of one core")
    print(f"  set drops: {r['drops'] or 'none'}; message drops in the synchroniser: {r['sync_drops'] or 'none'}")
    print(f"  {'stage':<14}{'median ms':>10}{'max ms':>9}")
    for k in ("convert", "silhouettes", "carve", "colour", "messages", "total", "latency"):
        v = r["timing"][k]
        print(f"  {k:<14}{1e3 * v['median']:>10.2f}{1e3 * v['max']:>9.2f}" +
              (f"   p99 {1e3 * v['p99']:.2f}" if k == "latency" else ""))
    print(f"  message handling (convert + messages) = {100 * handling / ms['total']:.1f} % of the node's time per set; "
          f"latency / processing = {ms['latency'] / ms['total']:.2f}")
    if r["net"]:
        mask = np.median([b for k, b in r["net"] if k == "mask"])
        colour = np.median([b for k, b in r["net"] if k == "colour"] or [0])
        raw = r["raw_bytes_per_set"]
        scale = n_cams * (mask + colour)
        print(f"  network per frame set: raw images {raw / 1e6:.2f} MB; masks + quarter colour "
              f"{scale / 1e6:.2f} MB ({raw / scale:.1f}x less); at 30 Hz {raw * 30 * 8 / 1e9:.2f} vs "
              f"{scale * 30 * 8 / 1e9:.2f} Gbit/s; on 1 GbE that is {raw * 8 / 1e6:.1f} vs {scale * 8 / 1e6:.1f} ms "
              f"of transfer per set")


def run_cross_process(cap_dir: Path, seconds: float, rate: float, resolution: int, node_qos: str,
                      publisher_reliability: str, extra: dict, silhouette_nodes: bool = False,
                      colour_scale: float = 0.25) -> dict:
    """carver_node and the cameras in processes of their own; returns the cameras' JSON report. With
    `silhouette_nodes`, one silhouette_node process per camera subtracts its background and publishes
    the mask and a `colour_scale` colour image, and the carver reads those (silhouettes: mask_topic)."""
    params = {"rig_file": str(cap_dir / "rig.yaml"), "silhouettes": "mask_topic", "resolution": resolution,
              "camera_timeout": 2.0, **extra}
    if node_qos != "default":
        params["image_reliability"] = node_qos
    with tempfile.TemporaryDirectory(prefix="bench_node_") as tmp:
        env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(60 + os.getpid() % 40))
        sils = []
        if silhouette_nodes:
            sils = _start_silhouette_nodes(cap_dir, Path(tmp), env, colour_scale)
            rig = yaml.safe_load((cap_dir / "rig.yaml").read_text())
            for c in rig["cameras"]:  # masks and small colour images from each camera's silhouette_node
                c["mask_topic"], c["image_topic"] = f"/{c['name']}/mask", f"/sil_{c['name']}/colour"
            (Path(tmp) / "carver_rig.yaml").write_text(yaml.safe_dump(rig))
            params["rig_file"], params["silhouettes"] = str(Path(tmp) / "carver_rig.yaml"), "mask_topic"
        pfile = Path(tmp) / "carver.yaml"
        pfile.write_text(json.dumps({"voxel_carver": {"ros__parameters": params}}))

        node = subprocess.Popen([sys.executable, "-m", "voxel_carving_ros.ros.carver_node", "--ros-args",
                                 "--params-file", str(pfile)], env=env, stdout=subprocess.DEVNULL,
                                stderr=open(Path(tmp) / "node.log", "w"))
        try:
            cam_env = dict(env, **({"FASTRTPS_DEFAULT_PROFILES_FILE": os.environ["CAMERAS_PROFILE"]}
                                   if os.environ.get("CAMERAS_PROFILE") else {}))
            script = Path(__file__).resolve().parents[1] / "test" / "cameras_process.py"
            masks = params["silhouettes"] == "mask_topic" and not sils  # else unread, or the nodes' own
            cams = subprocess.Popen([sys.executable, str(script),
                                     str(cap_dir), "--rate", str(rate), "--seconds", str(seconds)]
                                    + (["--masks"] if masks else [])
                                    + ["--reliability", publisher_reliability, "--qos-nodes", str(1 + len(sils))],
                                    env=cam_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            procs = {"cameras": cams.pid, "carver_node": node.pid, **{name: s.pid for name, s in sils}}
            cpu0: dict = {}
            cpu1: dict = {}
            t_ready = t_done = 0.0
            lines, before, after = [], {}, {}
            rss, sampling = [], [True]

            def sample():  # the node's resident memory every 10 s (a leak or a growing queue shows)
                t0 = time.monotonic()
                while sampling[0]:
                    try:
                        kb = int(next(ln for ln in Path(f"/proc/{node.pid}/status").read_text().splitlines()
                                      if ln.startswith("VmRSS")).split()[1])
                        rss.append((time.monotonic() - t0, kb / 1024))
                    except (OSError, StopIteration):
                        pass
                    time.sleep(10.0)

            import threading
            sampler = threading.Thread(target=sample, daemon=True)
            sampler.start()
            for line in cams.stdout:
                lines.append(line)
                if line.startswith("ready"):
                    before = _thread_cpu(node.pid)
                    cpu0 = {k: _process_cpu(pid) for k, pid in procs.items()}
                    t_ready = time.monotonic()
                elif line.startswith("done"):
                    after = _thread_cpu(node.pid)
                    cpu1 = {k: _process_cpu(pid) for k, pid in procs.items()}
                    t_done = time.monotonic()
            cams.wait(timeout=60)
            sampling[0] = False
            err = cams.stderr.read()
        finally:
            for name, proc in [("carver_node", node)] + sils:
                proc.terminate()
            for name, proc in [("carver_node", node)] + sils:
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    print(f"note: {name} did not stop within 20 s of SIGTERM; killed")
        lines = [ln for ln in lines if ln.startswith("{")]
        if cams.returncode != 0 or not lines:
            raise RuntimeError(f"cameras process failed ({cams.returncode}): {err[-2000:]}\n"
                               f"node log: {(Path(tmp) / 'node.log').read_text()[-2000:]}")
        threads: dict = {}
        for tid, (name, cpu) in after.items():
            key = "main (executor)" if tid == node.pid else name
            threads[key] = threads.get(key, 0.0) + cpu - before.get(tid, (name, 0.0))[1]
        out = json.loads(lines[-1])
        out["threads"] = threads
        out["rss_mb"] = rss
        # each process's CPU from the first frame sent to the last cloud drained, a share of one core
        out["cpu_share"] = {k: (cpu1[k] - cpu0[k]) / max(t_done - t_ready, 1e-9) for k in cpu1 if k in cpu0}
        return out


def _start_silhouette_nodes(cap_dir: Path, tmp: Path, env: dict, colour_scale: float) -> list:
    """One silhouette_node process per camera of the capture (masks from its background folder, a
    colour_scale colour image); returns [(name, Popen)] once each says it waits for images."""
    procs = []
    for cam in Capture(cap_dir).rig.names:
        f = tmp / f"sil_{cam}.yaml"
        f.write_text(json.dumps({f"sil_{cam}": {"ros__parameters": {
            "rig_file": str(cap_dir / "rig.yaml"), "camera": cam, "background_dir": str(cap_dir / "background"),
            "colour_scale": colour_scale}}}))
        procs.append((f"sil_{cam}", subprocess.Popen(
            [sys.executable, "-m", "voxel_carving_ros.ros.silhouette_node", "--ros-args", "-r", f"__node:=sil_{cam}",
             "--params-file", str(f)], env=env, stdout=subprocess.DEVNULL, stderr=open(tmp / f"sil_{cam}.log", "w"))))
    return procs


def _process_cpu(pid: int) -> float:
    """CPU seconds (user + system) a process has used (Linux /proc); 0 once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _thread_cpu(pid: int) -> dict:
    """tid -> (name, CPU seconds) of a process's threads (Linux /proc)."""
    out: dict = {}
    tick = os.sysconf("SC_CLK_TCK")
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[int(task.name)] = (name, (int(fields[11]) + int(fields[12])) / tick)
    return out


def report_cross(name: str, r: dict) -> list:
    diag = {k: v for st in r["diagnostics"].values() for k, v in st.items()}
    drops = {k.split(".", 1)[1]: v for k, v in diag.items() if k.startswith("dropped.") and v != "0"}
    sync = {k: v for k, v in diag.items() if ".dropped." in k}
    causes: dict = {}
    for k, v in sync.items():
        causes[k.rsplit(".", 1)[1]] = causes.get(k.rsplit(".", 1)[1], 0) + int(v)
    lat = np.array(r["latency_ms"]) if r["latency_ms"] else np.array([np.nan])
    lost = sum(int(v) for k, v in diag.items() if k.endswith(".lost_in_transport"))
    qos = sorted({v for k, v in diag.items() if k.endswith(".qos")})
    return [f"{name}: {'; '.join(qos) or '?'}", r["published"], r["clouds"], lost,
            ", ".join(f"{k} {v}" for k, v in sorted(drops.items())) or "none",
            ", ".join(f"{k} {v}" for k, v in sorted(causes.items())) or "0",
            f"{np.median(lat):.0f}", f"{np.percentile(lat, 99):.0f}",
            diag.get("total_ms.median", "-"),
            " / ".join(diag.get(f"{k}_ms.median", "-")
                       for k in ("convert", "silhouettes", "carve", "colour", "messages"))]


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--scaleout", action="store_true", help="also run silhouette nodes + mask_topic carver")
    ap.add_argument("--capture", help="reuse a capture folder (else a 640x480 `moving` capture is rendered)")
    ap.add_argument("--cross-process", action="store_true", help="cameras and carver_node in processes of their own")
    ap.add_argument("--node-qos", nargs="+", default=["default"],
                    help="image_reliability values to run the node with (default: the node's default)")
    ap.add_argument("--publisher-reliability", default="reliable", choices=("reliable", "best_effort"))
    ap.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE", help="more node parameters (YAML values)")
    ap.add_argument("--silhouette-nodes", action="store_true",
                    help="with --cross-process: one silhouette_node process per camera feeds the carver masks and "
                         "--colour-scale colour images (the scale-out layout), and each process's CPU is printed")
    ap.add_argument("--colour-scale", type=float, default=0.25)
    ap.add_argument("--size", default="640x480", help="image size of the rendered capture (WxH)")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    cap_dir = Path(args.capture) if args.capture else Path(tempfile.mkdtemp()) / "cap"
    if not args.capture:
        t = time.perf_counter()
        synthesize("moving", cap_dir, n_cameras=args.cameras, frames=4, size=(w, h), resolution=64)
        print(f"rendered {args.cameras} cameras x 4 frames at {w}x{h} in {time.perf_counter() - t:.1f} s")
    if args.cross_process:
        extra = {k: yaml.safe_load(v) for k, v in (a.split("=", 1) for a in args.set)}
        cap = Capture(cap_dir)
        n_cams, (cw, ch) = len(cap.rig.names), cap.image(cap.rig.names[0], cap.frames[0]).shape[1::-1]
        sil = extra.get("silhouettes", "mask_topic")
        sent = "rgb8 + mono8 mask" if sil == "mask_topic" and not args.silhouette_nodes else "rgb8"
        layout = (f"a silhouette_node process per camera (masks and {args.colour_scale:g}-scale colour to the carver), "
                  if args.silhouette_nodes else "")
        print(f"{n_cams} cameras {cw}x{ch} {sent} at {args.rate:g} Hz for {args.seconds:g} s from another process "
              f"({args.publisher_reliability} publishers), {layout}carver_node {args.resolution}^3 visual hull, "
              f"silhouettes from {'mask_topic' if args.silhouette_nodes else sil} {extra or ''}, "
              f"{os.cpu_count()} CPUs\n")
        rows = []
        for q in args.node_qos:
            r = run_cross_process(cap_dir, args.seconds, args.rate, args.resolution, q, args.publisher_reliability,
                                  extra, args.silhouette_nodes, args.colour_scale)
            rows.append(report_cross(q, r))
            if r.get("minutes") and len(r["minutes"]) > 1:
                print(f"per minute ({q}): " + "; ".join(f"min {m['minute']}: {m['clouds']} clouds, latency median "
                                                        f"{m['median_ms']:.0f} max {m['max_ms']:.0f} ms"
                                                        for m in r["minutes"]))
            if r.get("missing_s"):  # startup, or spread over the run
                m = r["missing_s"]
                print(f"sets without a cloud ({q}): {len(m)}, sent at s " + ", ".join(f"{t:g}" for t in m[:40])
                      + (" ..." if len(m) > 40 else ""))
            if r.get("rss_mb"):
                pts = r["rss_mb"][1::6] if len(r["rss_mb"]) > 12 else r["rss_mb"]
                print(f"node RSS ({q}), MB at t s: " + ", ".join(f"{t:.0f}: {mb:.0f}" for t, mb in pts))
            print(f"node CPU seconds by thread ({q}): " + ", ".join(
                f"{k} {v:.1f}" for k, v in sorted(r["threads"].items(), key=lambda kv: -kv[1]) if v >= 0.1))
            share = r["cpu_share"]
            sil_share = [v for k, v in share.items() if k.startswith("sil_")]
            print(f"CPU while streaming, share of one core ({q}): cameras {share.get('cameras', 0):.2f}, carver_node "
                  f"{share.get('carver_node', 0):.2f}"
                  + (f", {len(sil_share)} silhouette_nodes {sum(sil_share):.2f} (each {min(sil_share):.2f}-"
                     f"{max(sil_share):.2f})" if sil_share else "")
                  + f"; all {sum(share.values()):.2f} of {os.cpu_count()}")
        print("| node image_reliability: QoS got | sets in | clouds out | lost in transport | set drops "
              "| message drops (sync) | latency median ms | latency p99 ms | node ms per set "
              "| convert / silhouettes / carve / colour / messages ms |")
        print("|---|---:|---:|---:|---|---:|---:|---:|---:|---|")
        for row in rows:
            print("| " + " | ".join(str(x) for x in row) + " |")
        if os.environ.get("BENCH_THREADS"):
            print(rows)
        return
    print(f"{args.cameras} cameras 640x480 rgb8 at {args.rate:g} Hz, {args.resolution}^3 visual hull, "
          f"background subtraction, {os.cpu_count()} CPUs")
    report("raw images -> carver", run(cap_dir, args.seconds, args.rate, False, args.resolution), args.cameras)
    if args.scaleout:
        report("silhouette nodes -> masks -> carver", run(cap_dir, args.seconds, args.rate, True, args.resolution),
               args.cameras)


if __name__ == "__main__":
    main()
