"""Test-side helpers for the magp_node tests: start the node as its own process (resolved as
`ros2 run` does) and drive it from this process over DDS with synthetic cameras of known
metric geometry. Not a test module itself.

Run as a script it is a camera publisher process (the same `Rig` messages, no recording), for
tests that restart the publisher and for ``bench/soak.py``::

    python test/test_node_rig.py --cameras head,wrist --seed 7 --size 160x120 --rate 10 \
        --seconds 60

It waits until the node subscribes to every input, prints ``{"first_stamp": ns}``, streams
wall-clock stamped frames, and at the end (or on SIGTERM / SIGINT) prints
``{"frames_sent": n, ...}``; one line of JSON each.
"""

import os
import signal
import subprocess
import threading
import time

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy

import msg_adapters as ma

MS = 1_000_000


def pose7(T):
    q = ma.rotation_to_quaternion(T[:3, :3])
    return [float(v) for v in T[:3, 3]] + [float(v) for v in q]


def write_params(path, cameras, scene, extra=''):
    lines = ['/**:', '  ros__parameters:', f'    cameras: [{", ".join(cameras)}]',
             '    extrinsics:']
    for cam, T in zip(cameras, scene['cam_to_world']):
        lines.append(f'      {cam}: [{", ".join(repr(v) for v in pose7(T))}]')
    path.write_text('\n'.join(lines) + '\n' + extra)
    return path


# MAGP_TEST_WEIGHTS=PATH (or 'random'): the weights the node tests start magp_node with
WEIGHTS = os.environ.get('MAGP_TEST_WEIGHTS', '')


def start_node(executable, env, tmp, cameras, scene, *ros_args, extra_params=''):
    """magp_node with the cameras of `scene` posed by a params file in `tmp` (plus the lines
    `extra_params`), one model thread, MAGP_TEST_WEIGHTS when set, and `ros_args` (more
    --ros-args options)."""
    params = write_params(tmp / 'params.yaml', cameras, scene, extra_params)
    args = ['--ros-args', '--params-file', params, '-p', 'num_threads:=1', *ros_args]
    if WEIGHTS:
        args += ['-p', f'weights:={WEIGHTS}']
    return NodeProcess(executable, args, env, tmp / 'magp_node.log')


class NodeProcess:
    """magp_node as a separate process; output in ``log_path``."""

    def __init__(self, executable, args, env, log_path):
        self.log_path = log_path
        with open(log_path, 'wb') as log:
            self.proc = subprocess.Popen([executable, *map(str, args)], env=env, stdout=log,
                                         stderr=subprocess.STDOUT)

    def log(self):
        return self.log_path.read_text(errors='replace')

    def alive(self):
        return self.proc.poll() is None

    def stop(self, sig=signal.SIGINT, timeout=20):
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


class Rig:
    """Publishes the cameras' inputs and records every output of the node."""

    def __init__(self, cameras, scene, ns='', record=True):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from sensor_msgs.msg import CameraInfo, Image, PointCloud2
        self.cameras = list(cameras)
        self.scene = scene
        self.ns = ns = ns.rstrip('/')  # the node's namespace (__ns)
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f'magp_test_rig_{os.getpid()}', context=self.context)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.pubs = {}
        for cam in self.cameras:
            self.pubs[cam, 'image'] = self.node.create_publisher(
                Image, f'{ns}/{cam}/image_raw', qos)
            self.pubs[cam, 'camera_info'] = self.node.create_publisher(
                CameraInfo, f'{ns}/{cam}/camera_info', qos)
            self.pubs[cam, 'depth'] = self.node.create_publisher(
                Image, f'{ns}/{cam}/depth/image_raw', qos)
        self.lock = threading.Lock()
        self.published = {cam: set() for cam in self.cameras}  # every stamp sent, per camera
        self.received = {}
        self.diagnostics = []
        self.diagnostic_stamps = []  # header stamps (ns) of the node's DiagnosticArrays
        outputs = {f'{ns}/magp/points': PointCloud2, f'{ns}/magp/poses': PoseArray,
                   f'{ns}/magp/tokens': PointCloud2}
        for cam in self.cameras:
            outputs[f'{ns}/{cam}/magp/depth'] = Image
            outputs[f'{ns}/{cam}/magp/camera_info'] = CameraInfo
        self.output_topics = list(outputs)
        self.subs = []
        if record:  # record=False: a publisher only (no copies of the outputs kept)
            self.subs = [self.node.create_subscription(t, topic, self._recorder(topic), qos)
                         for topic, t in outputs.items()]
            self.subs.append(self.node.create_subscription(
                DiagnosticArray, '/diagnostics', self._on_diag, 10))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        self.messages = self._build_messages()

    def _spin(self):
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - context shut down at teardown
            pass

    def _recorder(self, topic):
        def cb(msg):
            with self.lock:
                self.received.setdefault(topic, []).append(
                    (ma.stamp_to_ns(msg.header.stamp), msg, time.monotonic()))
        return cb

    def _on_diag(self, msg):
        if any(s.name.startswith('magp_node') for s in msg.status):
            with self.lock:
                self.diagnostic_stamps.append(ma.stamp_to_ns(msg.header.stamp))
        for status in msg.status:
            if status.name.startswith('magp_node'):
                with self.lock:
                    self.diagnostics.append(
                        (time.monotonic(), int.from_bytes(status.level, 'little')
                     if isinstance(status.level, bytes) else int(status.level), status.message,
                         {kv.key: kv.value for kv in status.values}))

    def _build_messages(self):
        s = self.scene
        out = {}
        for i, cam in enumerate(self.cameras):
            frame = f'{cam}_optical'
            h, w = s['rgb'][i].shape[:2]
            out[cam, 'image'] = ma.numpy_to_image(s['rgb'][i], 'rgb8',
                                                  ma.make_header(0, frame))
            out[cam, 'camera_info'] = ma.intrinsics_to_camera_info(
                s['K'][i], w, h, header=ma.make_header(0, frame))
            if i % 2 == 0:  # both REP 118 encodings
                mm = np.round(s['depth'][i] * 1000).astype(np.uint16)
                out[cam, 'depth'] = ma.numpy_to_image(mm, '16UC1', ma.make_header(0, frame))
            else:
                out[cam, 'depth'] = ma.numpy_to_image(s['depth'][i].astype(np.float32), '32FC1',
                                                      ma.make_header(0, frame))
        return out

    # -- driving ------------------------------------------------------------------------------

    def wait_connected(self, node_proc, timeout=120):
        """Until the node subscribes to every input and publishes every output."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not node_proc.alive():
                raise AssertionError(f'magp_node exited early:\n{node_proc.log()}')
            subs = all(p.get_subscription_count() > 0 for p in self.pubs.values())
            pubs = all(s.get_publisher_count() > 0 for s in self.subs)
            if subs and pubs:
                time.sleep(0.5)  # let discovery settle both ways
                return
            time.sleep(0.1)
        raise AssertionError(f'magp_node never connected:\n{node_proc.log()}')

    def publish(self, stamp_ns, cams=None, kinds=('camera_info', 'image', 'depth'),
                jitter_ns=2 * MS, replace=None):
        """One frame: camera k stamped stamp_ns + k * jitter_ns. ``replace``:
        {(cam, kind): msg} sends that message instead (its stamp is set here)."""
        stamps = {}
        for k, cam in enumerate(self.cameras):
            if cams is not None and cam not in cams:
                continue
            st = stamp_ns + k * jitter_ns
            stamps[cam] = st
            self.published[cam].add(st)
            for kind in kinds:
                msg = (replace or {}).get((cam, kind), self.messages[cam, kind])
                if msg is None:
                    continue
                msg.header.stamp = ma.ns_to_stamp(st)
                self.pubs[cam, kind].publish(msg)
        return stamps

    def stream(self, seconds, rate=10.0, until=None, offset_ns=0, **kw):
        """Publish frames stamped with the wall clock (+ ``offset_ns``) for ``seconds``, or
        with ``until`` (called with the stamps so far) until it returns True, for at most
        ``seconds``. Returns the stamps (first camera's)."""
        stamps = []
        period = 1.0 / rate
        t_end = time.monotonic() + seconds
        nxt = time.monotonic()
        while time.monotonic() < t_end:
            st = time.time_ns() + offset_ns
            self.publish(st, **kw)
            stamps.append(st)
            if until is not None and until(stamps):
                break
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))
        return stamps

    def outputs(self, topic, since=None):
        with self.lock:
            items = list(self.received.get(topic, []))
        if since is not None:
            items = [x for x in items if x[2] >= since]
        return items

    def wait_for(self, predicate, timeout=20.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.05)
        return predicate()

    def stamps_out(self, topic, stamps):
        """Stamps from ``stamps`` that arrived on ``topic``."""
        got = {st for st, _, _ in self.outputs(topic)}
        return [s for s in stamps if s in got]

    def own_stamps(self, topic, stamps, jitter_ns=2 * MS):
        """The stamps a topic's messages carry for frames ``stamps``: per-camera outputs have
        their camera's image stamp (camera k is stamped k * jitter later)."""
        for k, cam in enumerate(self.cameras):
            if topic.startswith(f'{self.ns}/{cam}/'):
                return [s + k * jitter_ns for s in stamps]
        return stamps

    def counts(self, stamps):
        """Output topic -> how many of the frames ``stamps`` came out on it."""
        return {t: len(self.stamps_out(t, self.own_stamps(t, stamps)))
                for t in self.output_topics}

    def stream_until_outputs(self, count, seconds=60.0, **kw):
        """Stream frames until ``count`` of them came out on every output topic; their
        stamps. The node processes the newest set and skips what arrives meanwhile, so how
        many frames that takes depends on the machine's load."""
        stamps = self.stream(seconds, until=lambda st: min(self.counts(st).values()) >= count,
                             **kw)
        assert min(self.counts(stamps).values()) >= count, self.counts(stamps)
        return stamps

    def wait_subscribed(self, timeout=120):
        """Until something subscribes to every input topic; False on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in self.pubs.values()):
                time.sleep(0.5)  # let discovery settle both ways
                return True
            time.sleep(0.05)
        return False

    def close(self):
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=5.0)


def surface_error(points, scene):
    """Per point: |depth along the ray - true depth| (m) in the view where it is nearest."""
    best = np.full(len(points), np.inf)
    for K, T, d in zip(scene['K'], scene['cam_to_world'], scene['depth']):
        Tw = np.linalg.inv(T)
        pc = points @ Tw[:3, :3].T + Tw[:3, 3]
        z = pc[:, 2]
        with np.errstate(divide='ignore', invalid='ignore'):
            u = np.round(K[0, 0] * pc[:, 0] / z + K[0, 2])
            v = np.round(K[1, 1] * pc[:, 1] / z + K[1, 2])
        ok = (z > 0) & (u >= 0) & (u < d.shape[1]) & (v >= 0) & (v < d.shape[0])
        err = np.full(len(points), np.inf)
        err[ok] = np.abs(z[ok] - d[v[ok].astype(int), u[ok].astype(int)])
        best = np.minimum(best, err)
    return best


def cloud_xyz(msg):
    a = ma.pointcloud2_to_numpy(msg)
    return np.stack([a['x'], a['y'], a['z']], -1).astype(np.float64)


def main(argv=None):
    """A camera publisher process (see the module docstring)."""
    import argparse
    import json
    from magp_ros.training.synth import sample_views
    ap = argparse.ArgumentParser(description='synthetic cameras for magp_node')
    ap.add_argument('--cameras', default='head,wrist')
    ap.add_argument('--seed', type=int, default=7)
    ap.add_argument('--kind', default='tabletop')
    ap.add_argument('--size', default='160x120', help='WxH')
    ap.add_argument('--rate', type=float, default=10.0, help='frames per second')
    ap.add_argument('--seconds', type=float, default=60.0)
    ap.add_argument('--ns', default='', help="the node's namespace")
    args = ap.parse_args(argv)
    cameras = args.cameras.split(',')
    w, h = (int(v) for v in args.size.lower().split('x'))
    scene = sample_views(seed=args.seed, n_views=len(cameras), width=w, height=h,
                         kind=args.kind)
    rig = Rig(cameras, scene, ns=args.ns, record=False)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        if not rig.wait_subscribed():
            print(json.dumps({'error': 'no subscriber on the inputs'}), flush=True)
            return 1
        first = None
        sent = 0
        period = 1.0 / args.rate
        t_end = time.monotonic() + args.seconds
        nxt = time.monotonic()
        while not stop.is_set() and time.monotonic() < t_end:
            st = time.time_ns()
            rig.publish(st)
            sent += 1
            if first is None:
                first = st
                print(json.dumps({'first_stamp': st}), flush=True)
            nxt += period
            stop.wait(max(0.0, nxt - time.monotonic()))
        print(json.dumps({'frames_sent': sent, 'first_stamp': first, 'last_stamp': st if sent
                          else None, 'cameras': cameras}), flush=True)
    finally:
        rig.close()
    return 0


if __name__ == '__main__':
    import sys
    sys.exit(main())
