"""Large ROS 2 messages between two processes: Fast DDS defaults vs config/fastdds_shm.xml.

    python bench/bench_dds.py [--json out.json] [--seconds S] [--mb 5] [--quick]

A publisher process sends sensor_msgs/Image messages of about 5 MB (rgb8) as fast as it can
for S seconds (reliable, keep-last 5), a subscriber process receives them; both real rclpy on
rmw_fastrtps_cpp, on a private ROS domain. Reported per profile: messages/s received, MB/s,
latency (header stamp set just before publish -> receipt, one clock), and how many were
lost. The shared-memory profile is checked to be in effect: Fast DDS creates its segment in
/dev/shm with the size the profile asks for.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _benchutil as bu  # noqa: E402

HERE = os.path.abspath(__file__)
ROOT = os.path.dirname(os.path.dirname(HERE))
PROFILE = os.path.join(ROOT, "config", "fastdds_shm.xml")
TOPIC = "magp_bench/large"


def _qos():
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)


def subscriber(spec):
    import rclpy
    from sensor_msgs.msg import Image

    rclpy.init()
    node = rclpy.create_node("magp_bench_dds_sub")
    lat, arrivals, sizes = [], [], []

    def cb(msg):
        now = time.time_ns()
        lat.append((now - (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)) / 1e6)
        arrivals.append(now)
        sizes.append(len(msg.data))

    node.create_subscription(Image, TOPIC, cb, _qos())
    print("READY", flush=True)
    t_end = time.monotonic() + spec["timeout"]
    while time.monotonic() < t_end:
        rclpy.spin_once(node, timeout_sec=0.1)
        if arrivals and time.time_ns() - arrivals[-1] > 1.5e9:
            break                                           # the publisher is done
    shm = shm_segments()
    node.destroy_node()
    rclpy.shutdown()
    return {"received": len(arrivals), "latency_ms": lat, "arrivals_ns": arrivals,
            "bytes": sizes[0] if sizes else 0, "shm_segments_mb": shm}


def publisher(spec):
    import array

    import rclpy
    from sensor_msgs.msg import Image

    rclpy.init()
    node = rclpy.create_node("magp_bench_dds_pub")
    pub = node.create_publisher(Image, TOPIC, _qos())
    msg = Image()
    msg.height, msg.width = spec["height"], spec["width"]
    msg.encoding, msg.step = "rgb8", 3 * spec["width"]
    # array.array: rclpy takes it without the per-element path a numpy array would go through
    msg.data = array.array("B", os.urandom(msg.step * msg.height))
    t0 = time.monotonic()
    while pub.get_subscription_count() < 1:
        rclpy.spin_once(node, timeout_sec=0.05)
        if time.monotonic() - t0 > 20:
            raise RuntimeError("no subscriber matched within 20 s")
    time.sleep(0.5)                                         # let discovery settle both ways
    n, t0 = 0, time.monotonic()
    pub_ms = []
    while time.monotonic() - t0 < spec["seconds"]:
        now = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 10**9)
        t = time.perf_counter()
        pub.publish(msg)
        pub_ms.append((time.perf_counter() - t) * 1e3)
        n += 1
    dt = time.monotonic() - t0
    time.sleep(0.5)
    node.destroy_node()
    rclpy.shutdown()
    return {"published": n, "seconds": dt, "publish_call_ms": bu.stats_ms([x / 1e3 for x in pub_ms])}


def shm_segments():
    """{name: size MB} of the Fast DDS data segments in /dev/shm (the ports are not counted)."""
    out = {}
    try:
        for f in os.listdir("/dev/shm"):
            if f.startswith("fastrtps_") and not f.startswith("fastrtps_port") and not f.endswith("_el"):
                try:
                    out[f] = round(os.path.getsize(os.path.join("/dev/shm", f)) / 2**20, 1)
                except OSError:
                    pass
    except OSError:
        pass
    return out


def run_pair(profile, spec):
    env = dict(os.environ)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env["ROS_DOMAIN_ID"] = str(spec["domain"])
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    for k in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_FASTRTPS_USE_QOS_FROM_XML",
              "FASTDDS_BUILTIN_TRANSPORTS"):
        env.pop(k, None)
    if profile:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = profile
    before = set(shm_segments())
    sub = subprocess.Popen([sys.executable, HERE, "--role", "sub", "--spec", json.dumps(spec)], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = sub.stdout.readline()
        if "READY" not in line:
            raise RuntimeError(f"subscriber did not start: {line} {sub.stderr.read()[-2000:]}")
        pub = subprocess.run([sys.executable, HERE, "--role", "pub", "--spec", json.dumps(spec)], env=env,
                             capture_output=True, text=True, timeout=spec["seconds"] + 60)
        so, se = sub.communicate(timeout=spec["seconds"] + 60)
    finally:
        if sub.poll() is None:
            sub.kill()
    if pub.returncode != 0:
        raise RuntimeError(f"publisher failed: {pub.stderr[-2000:]}")
    if sub.returncode != 0:
        raise RuntimeError(f"subscriber failed: {se[-2000:]}")
    p = json.loads([ln for ln in pub.stdout.splitlines() if ln.startswith("{")][-1])
    s = json.loads([ln for ln in so.splitlines() if ln.startswith("{")][-1])
    arr = s.pop("arrivals_ns")
    lat = s.pop("latency_ms")
    span = (arr[-1] - arr[0]) / 1e9 if len(arr) > 1 else float("nan")
    rate = (len(arr) - 1) / span if len(arr) > 1 else 0.0
    # segments that appeared during this pair's run: the two participants' own
    s["shm_segments_mb"] = sorted(v for k, v in s["shm_segments_mb"].items() if k not in before)
    errs = [ln for ln in (pub.stderr + se).splitlines() if "Error" in ln or "error" in ln][:5]
    return {"profile": os.path.relpath(profile, ROOT) if profile else "Fast DDS defaults",
            "message_mb": s["bytes"] / 1e6, "published": p["published"], "received": s["received"],
            "publish_seconds": p["seconds"], "received_per_s": rate, "mb_per_s": rate * s["bytes"] / 1e6,
            "latency_ms": bu.stats_ms([x / 1e3 for x in lat]) if lat else None,
            "publish_call_ms": p["publish_call_ms"], "shm_segments_mb": s["shm_segments_mb"], "dds_errors": errs}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json")
    ap.add_argument("--seconds", type=float, default=None, help="publishing time per profile (default 6, quick 2)")
    ap.add_argument("--mb", type=float, default=5.0, help="message size in MB (rgb8 image, 1024 rows)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--threads", type=int, help="ignored (run_all passes it to every own benchmark)")
    ap.add_argument("--role", choices=("pub", "sub"), help=argparse.SUPPRESS)
    ap.add_argument("--spec", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role:
        spec = json.loads(args.spec)
        print(json.dumps((publisher if args.role == "pub" else subscriber)(spec)), flush=True)
        return 0

    seconds = args.seconds or (2.0 if args.quick else 6.0)
    height = 1024
    width = max(1, int(round(args.mb * 1e6 / (3 * height))))
    spec = {"seconds": seconds, "height": height, "width": width, "timeout": seconds + 40,
            "domain": 150 + os.getpid() % 60}
    load_before = bu.other_load(0.5)
    runs, F = [], []
    for profile in (None, PROFILE):
        try:
            runs.append(run_pair(profile, spec))
        except Exception as e:  # noqa: BLE001 - reported, not invented
            runs.append({"profile": os.path.relpath(profile, ROOT) if profile else "Fast DDS defaults", "error": str(e)[-1500:]})
    load_after = bu.other_load(0.5)
    load = max(load_before, load_after, key=lambda x: x["other_cores_busy"])
    for r in runs:
        if "error" in r:
            F.append(bu.figure(f"{r['profile']}: {args.mb:g} MB Image", None, note="failed: " + r["error"].splitlines()[-1]))
            continue
        lost = r["published"] - r["received"]
        F.append(bu.figure(f"{r['message_mb']:.1f} MB Image, two processes, {r['profile']}: received rate",
                           round(r["received_per_s"], 1), "msg/s",
                           note=f"{r['mb_per_s']:.0f} MB/s; latency p50 {r['latency_ms']['median']:.1f} ms, p95 {r['latency_ms']['p95']:.1f} ms; "
                                f"{r['received']}/{r['published']} received (keep-last 5: a slow reader skips, it does not queue)"
                                + (f"; shm segments {r['shm_segments_mb']} MB" if r["shm_segments_mb"] else "")))
    res = {"name": "dds", "load": load, "load_label": bu.load_label(load), "figures": F,
           "details": {"runs": runs, "spec": spec}, "machine": bu.machine_info(), "quick": bool(args.quick)}
    print(f"dds benchmark ({res['load_label']})")
    for f in F:
        print(f"  {f['name']}: {f['value']} {f['unit']}  [{f['note']}]")
    if args.json:
        bu.write_json(args.json, res)
    return 0 if all("error" not in r for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
