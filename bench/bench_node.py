"""magp_node end to end over DDS: sustained output rate, latency, memory, time per stage.

    python bench/bench_node.py [--seconds 30] [--rate 15] [--size 640x480] [--weights PATH]
                               [--min-frame-period S] [--no-shm] [--json out.json]

Three processes on a private ROS domain, real rclpy on rmw_fastrtps_cpp, configured as the
README recommends for cameras (shared-memory Fast DDS profile, min_frame_period 0.05 s):
- magp_node (the installed executable, as `ros2 run` finds it), two cameras with extrinsics;
- a camera process publishing both cameras' rgb8 image, 16UC1 depth (mm) and camera info at
  --rate Hz (sensor-data QoS, stamps from the wall clock, the second camera 3 ms after the
  first, like free-running drivers);
- this process, subscribing to every output and to /diagnostics.

Reported after a warm-up: output rate (sets/s on magp/points), latency stamp -> received for
magp/poses (published after the cloud, depth and camera infos of its set, so it bounds the
node's stamp -> publish from above) and magp/points, the node's own stamp -> publish
latency and per-stage times from /diagnostics (median over 1 s windows), the node's RSS
(max of 1 s samples) and CPU, and dropped sets.
"""
from __future__ import annotations

import argparse
import fcntl
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _benchutil as bu  # noqa: E402

HERE = os.path.abspath(__file__)
ROOT = os.path.dirname(os.path.dirname(HERE))
CAMERAS = ['cam0', 'cam1']
# --rig: (views, the synthetic rig drawn, cameras that publish depth; None: --depth-cameras)
RIGS = {
    'rgbd': (2, None, None),                 # two RGB-D cameras (the default)
    'stereo': (2, 'stereo', ()),             # a posed RGB stereo pair
    'head_wrist': (2, 'head+wrist', ()),     # posed head + wrist RGB
    'rgb3': (3, 'ring', ()),                 # three posed RGB cameras
}
STAGES = ('arrival', 'sync', 'queue', 'decode', 'model', 'backproject', 'serialise', 'publish')
MS = 1_000_000


def claim_domain():
    """A ROS_DOMAIN_ID no test session or other benchmark holds (same locks as conftest)."""
    for i in range(100):
        domain = 1 + (os.getpid() + i) % 100
        f = open(os.path.join(tempfile.gettempdir(), f'magp_ros_test_domain_{domain}.lock'), 'w')
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        return domain, f
    raise RuntimeError('no free ROS domain id in 1..100')


def node_command():
    exe = os.path.join(sys.prefix, 'lib', 'magp_ros', 'magp_node')
    if os.access(exe, os.X_OK):
        return [exe]
    return [sys.executable, '-m', 'magp_ros.node']


def scene(width, height, rig='rgbd', seed=None):
    """The rig's held scene: seed 1's tabletop for RGB-D, else the first tabletop seed that
    draws the rig (the same scene whatever the image size). `seed`: that seed's scene of any
    kind instead, which must draw the rig."""
    from magp_ros.training.synth import sample_views
    views, want, _ = RIGS[rig]
    if seed is not None:
        s = sample_views(seed, views, width, height)
        if want is not None and s['rig'] != want:
            raise ValueError(f'scene seed {seed} draws a {s["rig"]} rig, not {want}')
        return s
    if want is None:
        return sample_views(seed=1, n_views=views, width=width, height=height, kind='tabletop')
    for seed in range(1, 200):
        if draws_rig(seed, rig, 'tabletop'):
            s = sample_views(seed, views, width, height, 'tabletop')
            assert s['rig'] == want, (seed, s['rig'])
            return s
    raise RuntimeError(f'no tabletop seed below 200 draws a {want} rig')


def draws_rig(seed, rig, kind=None):
    """Whether `seed`'s synthetic scene (of `kind`, None: drawn) draws the rig's cameras: a
    16x12 render, since the draw does not depend on the image size."""
    from magp_ros.training.synth import sample_views
    views, want, _ = RIGS[rig]
    return sample_views(seed, views, 16, 12, kind)['rig'] == want


def cameras(rig):
    return [f'cam{i}' for i in range(RIGS[rig][0])]


def depth_cameras(rig):
    """The rig's cameras that publish depth by default."""
    fixed = RIGS[rig][2]
    return list(cameras(rig) if fixed is None else fixed)


def params_yaml(path, s, args):
    import msg_adapters as ma
    lines = ['/**:', '  ros__parameters:', f'    cameras: [{", ".join(args.cameras)}]',
             f'    min_frame_period: {args.min_frame_period}', '    extrinsics:']
    for cam, T in zip(args.cameras, s['cam_to_world']):
        q = ma.rotation_to_quaternion(T[:3, :3])
        vals = [float(v) for v in T[:3, 3]] + [float(v) for v in q]
        lines.append(f'      {cam}: [{", ".join(repr(v) for v in vals)}]')
    if args.weights:
        lines.append(f'    weights: {json.dumps(args.weights)}')
    if args.threads:
        lines.append(f'    num_threads: {args.threads}')
    if args.queue_depth:
        lines.append(f'    queue_depth: {args.queue_depth}')
    if args.sets_in_flight:
        lines.append(f'    sets_in_flight: {args.sets_in_flight}')
    with open(path, 'w') as f:
        f.write('\n'.join(lines) + '\n')


# -- the camera process ---------------------------------------------------------------------------

def cameras_main(args):
    import numpy as np
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image
    import msg_adapters as ma

    w, h = args.size
    s = scene(w, h, args.rig, args.scene_seed)
    rclpy.init()
    node = rclpy.create_node('magp_bench_cameras')
    msgs, pubs = {}, {}
    for i, cam in enumerate(args.cameras):
        frame = f'{cam}_optical'
        hd = ma.make_header(0, frame)
        msgs[cam] = [
            ma.intrinsics_to_camera_info(s['K'][i], w, h, header=hd),
            ma.numpy_to_image(s['rgb'][i], 'rgb8', hd),
            ma.numpy_to_image(np.round(s['depth'][i] * 1000).astype(np.uint16), '16UC1', hd)
            if cam in args.depth_cameras else None,       # an RGB camera: no depth topic at all
        ]
        pubs[cam] = [node.create_publisher(CameraInfo, f'{cam}/camera_info',
                                           qos_profile_sensor_data),
                     node.create_publisher(Image, f'{cam}/image_raw', qos_profile_sensor_data),
                     node.create_publisher(Image, f'{cam}/depth/image_raw',
                                           qos_profile_sensor_data)
                     if cam in args.depth_cameras else None]
    print('READY', flush=True)
    period = 1.0 / args.rate
    sent = 0
    t_end = time.monotonic() + args.seconds
    nxt = time.monotonic()
    while time.monotonic() < t_end:
        base = time.time_ns()
        for i, cam in enumerate(args.cameras):
            if i:
                time.sleep(0.003)
            stamp = ma.ns_to_stamp(base + i * 3 * MS)
            for msg, pub in zip(msgs[cam], pubs[cam]):
                if msg is None:
                    continue
                msg.header.stamp = stamp
                pub.publish(msg)
        sent += 1
        nxt += period
        time.sleep(max(0.0, nxt - time.monotonic()))
    print(json.dumps({'frames_sent': sent, 'seconds': args.seconds}), flush=True)
    node.destroy_node()
    rclpy.shutdown()


# -- this process: outputs, diagnostics, memory ---------------------------------------------------

def stop_run(cams, node, rx, node_log, lock, timeout):
    """Tear a run down: kill the camera process, SIGINT the node (SIGKILL after `timeout` s),
    close the receiver, the node's log and the domain lock. Returns the node's exit code, or
    'killed'."""
    if cams is not None and cams.poll() is None:
        cams.kill()
    node.send_signal(signal.SIGINT)
    try:
        node_rc = node.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        node.kill()
        node_rc = 'killed'
    rx.close()
    node_log.close()
    lock.close()
    return node_rc


class Receiver:
    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import PointCloud2
        self.rclpy = rclpy
        rclpy.init()
        self.node = rclpy.create_node('magp_bench_receiver')
        self.lock = threading.Lock()
        self.arrivals = {'magp/points': [], 'magp/poses': [], 'magp/tokens': []}
        self.diag = []
        qos = QoSProfile(depth=5)
        for topic, t in (('magp/points', PointCloud2), ('magp/poses', PoseArray),
                         ('magp/tokens', PointCloud2)):
            self.node.create_subscription(t, topic, self._recorder(topic), qos)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - shut down at the end
            pass

    def _recorder(self, topic):
        def cb(msg):
            now = time.time_ns()
            st = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            n = msg.width * msg.height if hasattr(msg, 'width') else 0
            with self.lock:
                self.arrivals[topic].append((now, st, n))
        return cb

    def _on_diag(self, msg):
        for s in msg.status:
            if s.name.startswith('magp_node'):
                with self.lock:
                    self.diag.append((time.time_ns(), {kv.key: kv.value for kv in s.values}))

    def connected(self):
        pubs = self.node.get_publishers_info_by_topic('/magp/points')
        return len(pubs) > 0

    def close(self):
        # the spin thread must be out of rcl before the node goes: destroying a node that a
        # thread still waits on can abort the process at exit (seen once in CI: SIGABRT)
        self.executor.shutdown(timeout_sec=5.0)
        self.thread.join(timeout=5.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown()


TRACE_KEYS = ('sets published', 'sets dropped (model busy)', 'sets skipped (bad input)',
              'latency p50 (ms)', 'stage model p50 (ms)', 'queue worker')


def _num(v):
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return None if x != x else x


def _median(xs):
    import numpy as np
    xs = [x for x in xs if x is not None]
    return float(np.median(xs)) if xs else None


def graph_env(domain, shm):
    """The environment of a benchmark's ROS graph (private domain, Fast DDS on loopback, the
    shared-memory profile or Fast DDS's defaults), for its child processes; this process's
    own rclpy gets the same settings."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), RMW_IMPLEMENTATION='rmw_fastrtps_cpp',
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    env.pop('ROS_LOCALHOST_ONLY', None)
    keys = ['ROS_DOMAIN_ID', 'RMW_IMPLEMENTATION', 'ROS_AUTOMATIC_DISCOVERY_RANGE']
    if shm:
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = os.path.join(ROOT, 'config', 'fastdds_shm.xml')
        keys.append('FASTRTPS_DEFAULT_PROFILES_FILE')
    else:   # really the defaults, even where the shell exported a profile
        env.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
        os.environ.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
    os.environ.update({k: env[k] for k in keys})
    return env


def bench(args):
    import numpy as np
    import psutil

    domain, lock = claim_domain()
    env = graph_env(domain, args.shm)
    load_before = bu.other_load(1.0)

    tmp = tempfile.mkdtemp(prefix='magp_bench_node_')
    w, h = args.size
    params = os.path.join(tmp, 'params.yaml')
    params_yaml(params, scene(w, h, args.rig, args.scene_seed), args)
    log_path = os.path.join(tmp, 'magp_node.log')
    node_log = open(log_path, 'wb')
    node = subprocess.Popen(node_command() + ['--ros-args', '--params-file', params], env=env,
                            stdout=node_log, stderr=subprocess.STDOUT)
    rx = Receiver()
    cams = None
    try:
        deadline = time.monotonic() + 180
        while not rx.connected():
            if node.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f'magp_node did not come up:\n{open(log_path).read()}')
            time.sleep(0.2)
        total = args.warmup + args.seconds
        cams = subprocess.Popen([sys.executable, HERE, '--cameras-process', '--seconds',
                                 str(total), '--rate', str(args.rate), '--size',
                                 f'{w}x{h}', '--rig', args.rig,
                                 '--depth-cameras', ','.join(args.depth_cameras)]
                                + ([] if args.scene_seed is None else ['--scene-seed', str(args.scene_seed)]),
                                env=env, stdout=subprocess.PIPE, text=True)
        if cams.stdout.readline().strip() != 'READY':
            raise RuntimeError('camera process failed to start')
        proc = psutil.Process(node.pid)
        proc.cpu_percent(None)
        t_start = time.time_ns()
        t_measure = t_start + int(args.warmup * 1e9)
        rss, cpu = [], []
        while cams.poll() is None:
            time.sleep(1.0)
            if time.time_ns() > t_measure:
                rss.append(proc.memory_info().rss / 2**20)
                cpu.append(proc.cpu_percent(None))
            else:
                proc.cpu_percent(None)
        t_end = time.time_ns()
        cam_report = json.loads(cams.stdout.read().strip().splitlines()[-1])
        time.sleep(1.5)  # the last sets in flight
        load_after = bu.other_load(1.0)
    finally:
        node_rc = stop_run(cams, node, rx, node_log, lock, timeout=20)

    with rx.lock:
        arrivals = {k: list(v) for k, v in rx.arrivals.items()}
        diag = list(rx.diag)
    # the cameras publish from READY (t_start) for `total` seconds: the window ends with their
    # last frame, not when this process noticed their exit (up to a second later, no input)
    win = (t_measure, min(t_end, t_start + int(total * 1e9)))

    def in_window(items):
        return [a for a in items if win[0] <= a[1] <= win[1]]

    pts = in_window(arrivals['magp/points'])
    poses = in_window(arrivals['magp/poses'])
    seconds = (win[1] - win[0]) / 1e9
    rate = len(pts) / seconds if seconds > 0 else 0.0
    lat_poses = [(r - s) / 1e6 for r, s, _ in poses]
    lat_points = [(r - s) / 1e6 for r, s, _ in pts]
    dwin = [d for t, d in diag if win[0] <= t <= win[1] + 1e9]
    node_p50 = _median([_num(d.get('latency p50 (ms)')) for d in dwin])
    node_p95 = _median([_num(d.get('latency p95 (ms)')) for d in dwin])
    stages = {s: _median([_num(d.get(f'stage {s} p50 (ms)')) for d in dwin]) for s in STAGES}
    last = diag[-1][1] if diag else {}
    dropped = int(last.get('sets dropped (model busy)', 0) or 0)
    published = int(last.get('sets published', 0) or 0)

    def pct(xs, q):
        return float(np.percentile(xs, q)) if xs else None

    p50, p95 = pct(lat_poses, 50), pct(lat_poses, 95)
    published_share = len(pts) / max(1.0, seconds * args.rate)
    rss_max = max(rss) if rss else None
    load_label = bu.load_label(load_before if load_before['other_cores_busy'] >= load_after[
        'other_cores_busy'] else load_after)
    F = bu.figure
    kinds = ['RGB-D' if c in args.depth_cameras else 'RGB' for c in args.cameras]
    cfg = (f'{len(args.cameras)} cameras {w}x{h} RGB-D' if all(k == 'RGB-D' for k in kinds) else
           f'cameras {w}x{h} {" + ".join(kinds)}') + f' in at {args.rate:g} Hz'
    figures = [
        F(f'target: sustained output rate ({cfg})', round(rate, 2), 'Hz', '>= 10', rate >= 10),
        F('target: p50 latency stamp -> publish (magp/poses received)',
          None if p50 is None else round(p50, 1), 'ms', '<= 100', p50 is not None and p50 <= 100),
        F('target: p95 latency stamp -> publish (magp/poses received)',
          None if p95 is None else round(p95, 1), 'ms', '<= 150', p95 is not None and p95 <= 150),
        F('target: magp_node RSS (max)', None if rss_max is None else round(rss_max), 'MB',
          '<= 1536', rss_max is not None and rss_max <= 1536),
        F('node stamp -> publish p50 / p95 (diagnostics, median of 1 s windows)',
          None if node_p50 is None else f'{node_p50:.1f} / {node_p95:.1f}', 'ms'),
        # the performance issue's targets: every input set out (within one at the window's
        # edges), and p50 stamp -> publish as the node measures it right after publishing
        F(f'target: every input set published ({args.rate:g} Hz in)', round(rate, 2), 'Hz',
          f'>= {args.rate:g}', len(pts) >= int(seconds * args.rate) - 1,
          note=f'{len(pts)} sets in {seconds:.1f} s'),
        F('target: node stamp -> publish p50 (diagnostics)', node_p50, 'ms', '<= 70',
          node_p50 is not None and node_p50 <= 70),
        F('input sets published', round(published_share, 3), '',
          note=f'{len(pts)} of {seconds * args.rate:.0f} sets in'),
        F('magp/points stamp -> received p50 / p95',
          None if not lat_points else f'{pct(lat_points, 50):.1f} / {pct(lat_points, 95):.1f}',
          'ms', note=f'{int(np.median([n for _, _, n in pts])) if pts else 0} points per cloud'),
        F('magp_node CPU (mean)', None if not cpu else round(float(np.mean(cpu))), '%',
          note='100% = one core'),
        F('sets dropped (model busy) / published, whole run', f'{dropped} / {published}'),
    ]
    for s in STAGES:
        figures.append(F(f'stage {s} (p50)', None if stages[s] is None else round(stages[s], 2),
                         'ms'))
    return {
        'name': 'node',
        'figures': figures,
        'load_label': load_label,
        'load': {'before': load_before, 'after': load_after},
        'machine': bu.machine_info(),
        'details': {
            'config': {'rig': args.rig, 'scene_seed': args.scene_seed, 'cameras': args.cameras, 'depth_cameras': args.depth_cameras,
                       'size': [w, h], 'rate_hz': args.rate,
                       'seconds': args.seconds, 'warmup_s': args.warmup,
                       'min_frame_period': args.min_frame_period, 'shm_profile': args.shm,
                       'weights': args.weights or 'shipped', 'threads': args.threads or 'default'},
            'frames_sent': cam_report.get('frames_sent'),
            'outputs_in_window': len(pts),
            'published_share': published_share,
            # the node's own account of the whole run: sets it formed and dropped for a busy model
            'dropped_share': dropped / (dropped + published) if dropped + published else None,
            'latency_poses_p50_p95_ms': [p50, p95],
            'cpu_mean_percent': float(np.mean(cpu)) if cpu else None,
            'latency_poses_ms': bu.stats_ms([x / 1e3 for x in lat_poses]) if lat_poses else None,
            'latency_points_ms': bu.stats_ms([x / 1e3 for x in lat_points]) if lat_points else None,
            'node_latency_ms': {'p50': node_p50, 'p95': node_p95},
            'stages_ms_p50': stages,
            'rss_mb': rss,
            'cpu_percent': cpu,
            'node_exit_code': node_rc,
            # the node's own account, second by second from the cameras' start: where in
            # the run sets were dropped or skipped
            'diagnostics_trace': [
                {'t_s': round((t - t_start) / 1e9, 2),
                 **{k: _num(d.get(k)) for k in TRACE_KEYS}} for t, d in diag],
        },
    }


def table(res):
    rows = [('figure', 'value', 'target', 'result')]
    for f in res['figures']:
        ok = '' if f['pass'] is None else ('PASS' if f['pass'] else 'FAIL')
        v = '-' if f['value'] is None else f'{f["value"]} {f["unit"]}'.strip()
        rows.append((f['name'].removeprefix('target: '), v, f['target'] or '', ok))
    widths = [max(len(str(r[i])) for r in rows) for i in range(4)]
    lines = ['  '.join(str(c).ljust(wd) for c, wd in zip(r, widths)) for r in rows]
    lines.insert(1, '  '.join('-' * wd for wd in widths))
    return '\n'.join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--seconds', type=float, default=30.0, help='measured seconds')
    ap.add_argument('--warmup', type=float, default=8.0, help='seconds before measuring')
    ap.add_argument('--rate', type=float, default=15.0, help='camera frame rate (Hz)')
    ap.add_argument('--size', default='640x480', help='image size WxH')
    ap.add_argument('--weights', default='', help="node's weights (default: shipped)")
    ap.add_argument('--threads', type=int, default=0, help="node's num_threads (0: default)")
    ap.add_argument('--queue-depth', type=int, default=0,
                    help="node's queue_depth (0: its default)")
    ap.add_argument('--sets-in-flight', type=int, default=0,
                    help="node's sets_in_flight (0: its default)")
    ap.add_argument('--min-frame-period', type=float, default=0.05,
                    help='node parameter min_frame_period (s); the README\'s recommended '
                         '0.75 x the frame period (0 = wait for the next frame, as '
                         'message_filters does without an inter-message bound)')
    ap.add_argument('--shm', action=argparse.BooleanOptionalAction, default=True,
                    help='all three processes use config/fastdds_shm.xml, the profile the '
                         'README recommends for images (--no-shm: Fast DDS defaults)')
    ap.add_argument('--rig', choices=sorted(RIGS), default='rgbd',
                    help='rgbd: two RGB-D cameras; stereo: a posed RGB stereo pair; head_wrist: '
                         'posed head + wrist RGB; rgb3: three posed RGB cameras (RGB rigs '
                         'publish image and camera info only)')
    ap.add_argument('--depth-cameras', default=None,
                    help=f'with --rig rgbd: cameras that publish depth, comma-separated (default: '
                         f'all of {",".join(CAMERAS)}; e.g. {CAMERAS[0]} for an RGB-D head and an '
                         f'RGB wrist, "" for RGB only); the rest publish image and camera info only')
    ap.add_argument('--scene-seed', type=int, default=None,
                    help="this seed's synthetic scene (any kind; it must draw the rig) instead "
                         "of the rig's held scene")
    ap.add_argument('--quick', action='store_true', help='short run (smoke test)')
    ap.add_argument('--json', help='write the results here')
    ap.add_argument('--cameras-process', action='store_true', help=argparse.SUPPRESS)
    args = ap.parse_args()
    args.size = tuple(int(v) for v in args.size.lower().split('x'))
    args.cameras = cameras(args.rig)
    if RIGS[args.rig][2] is not None and args.depth_cameras and not args.cameras_process:
        ap.error(f'--depth-cameras is for --rig rgbd; --rig {args.rig} has no depth camera')
    args.depth_cameras = (depth_cameras(args.rig) if args.depth_cameras is None else
                          [c for c in args.depth_cameras.split(',') if c])
    unknown = sorted(set(args.depth_cameras) - set(args.cameras))
    if unknown:
        ap.error(f'--depth-cameras: {unknown} not in {args.cameras}')
    if args.cameras_process:
        return cameras_main(args)
    if args.quick:
        args.seconds, args.warmup = 8.0, 5.0
    res = bench(args)
    print(f'magp_node bench ({res["load_label"]}):')
    print(table(res))
    if args.json:
        bu.write_json(args.json, res)
    return 0


if __name__ == '__main__':
    sys.exit(main())
