#!/usr/bin/env python3
"""Benchmark msg_adapters on 640x480 data, rclpy and rosbags messages.

Prints one row per operation: median and best time over --repeat runs, the time of a
plain ``np.frombuffer(data, np.uint8).copy()`` of the same message bytes measured in
the same process, their ratio, and the target where there is one.

    .venv/bin/python bench/bench_adapters.py [--repeat 30] [--json out.json]
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

import msg_adapters as ma  # noqa: E402

W, H = 640, 480


def timeit(fn, repeat):
    fn()  # warm up (imports, page faults)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3, min(times) * 1e3


def plain_copy_ms(data, repeat):
    return timeit(lambda: np.frombuffer(data, np.uint8).copy(), repeat)[0]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeat', type=int, default=30, help='timed runs per operation')
    ap.add_argument('--json', metavar='PATH', help='also write the results as JSON')
    args = ap.parse_args(argv)
    rep = max(3, args.repeat)

    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import Image as RImage
    ts = get_typestore(Stores.ROS2_JAZZY)
    families = {'rclpy': None, 'rosbags': ts}

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth_mm = rng.integers(300, 5000, (H, W), dtype=np.uint16)
    depth_mm[rng.random((H, W)) < 0.1] = 0
    K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
    pts = rng.normal(size=(H * W, 3)).astype(np.float32)
    cols = rng.integers(0, 256, (H * W, 3), dtype=np.uint8)
    tokens = rng.normal(size=(2, 768, 128)).astype(np.float32)

    rows = []

    def row(name, fam, fn, data, target=None, reps=rep):
        med, best = timeit(fn, reps)
        base = plain_copy_ms(data, rep)
        ok = None
        if target is not None:
            kind, limit = target
            ok = (med / base < limit) if kind == 'ratio' else (med < limit)
        rows.append(dict(op=name, family=fam, median_ms=med, best_ms=best, bytes=len(memoryview(data)),
                         plain_copy_ms=base, ratio=med / base if base else float('nan'),
                         target=None if target is None else
                         (f'< {target[1]}x copy' if target[0] == 'ratio' else f'< {target[1]} ms'),
                         ok=ok))

    for fam, cls in families.items():
        img = {e: ma.numpy_to_image(a, e, cls=cls) for e, a in
               [('rgb8', rgb), ('bgr8', rgb), ('mono8', rgb[..., 0].copy()), ('16UC1', depth_mm)]}
        data = img['rgb8'].data
        row('image_to_numpy rgb8 (view)', fam, lambda: ma.image_to_numpy(img['rgb8']), data, ('ratio', 2))
        row('image_to_numpy rgb8 + copy', fam, lambda: ma.image_to_numpy(img['rgb8']).copy(), data, ('ratio', 2))
        row('image_to_rgb rgb8', fam, lambda: ma.image_to_rgb(img['rgb8']), data, ('ratio', 2))
        row('image_to_rgb bgr8', fam, lambda: ma.image_to_rgb(img['bgr8']), img['bgr8'].data, ('ratio', 2))
        row('image_to_rgb mono8', fam, lambda: ma.image_to_rgb(img['mono8']), img['mono8'].data)
        row('depth_to_metres 16UC1', fam, lambda: ma.depth_to_metres(img['16UC1']), img['16UC1'].data)
        row('numpy_to_image rgb8', fam, lambda: ma.numpy_to_image(rgb, 'rgb8', cls=cls), data)

        cloud = ma.points_to_pointcloud2(pts, cols, cls=cls)
        row('points_to_pointcloud2 307200 xyzrgb', fam,
            lambda: ma.points_to_pointcloud2(pts, cols, cls=cls), cloud.data, ('ms', 10))
        row('pointcloud2_to_numpy 307200 xyzrgb', fam,
            lambda: ma.pointcloud2_to_numpy(cloud), cloud.data, ('ms', 5))

        def xyz():
            a = ma.pointcloud2_to_numpy(cloud)
            return np.stack([a['x'], a['y'], a['z']], axis=-1)
        row('pointcloud2_to_numpy + xyz (N,3) copy', fam, xyz, cloud.data)

        info = ma.intrinsics_to_camera_info(K, W, H, cls=cls)
        row('depth_to_pointcloud2 16UC1 + rgb8', fam,
            lambda: ma.depth_to_pointcloud2(img['16UC1'], info, img['rgb8'], cls=cls),
            ma.depth_to_pointcloud2(img['16UC1'], info, img['rgb8'], cls=cls).data)
        tmsg = ma.tokens_to_msg(tokens, cls=cls)
        row('tokens_to_msg 2x768x128', fam, lambda: ma.tokens_to_msg(tokens, cls=cls), tmsg.data)
        row('tokens_from_msg 2x768x128 (view)', fam, lambda: ma.tokens_from_msg(tmsg), tmsg.data)

    # Building a large rclpy message: what `msg.data = arr` costs vs the array.array path.
    rdata = ma.numpy_to_image(rgb, 'rgb8').data

    def naive():
        m = RImage(height=H, width=W, encoding='rgb8', step=W * 3)
        m.data = rgb.reshape(-1)  # rosidl iterates the numpy array element by element
        return m

    def setter():
        import array
        m = RImage(height=H, width=W, encoding='rgb8', step=W * 3)
        buf = array.array('B')
        buf.frombytes(rgb.reshape(-1))
        m.data = buf  # public setter: copies the array.array once more when checks are off
        return m

    row('rclpy Image build: naive msg.data = ndarray', 'rclpy', naive, rdata, reps=3)
    row('rclpy Image build: array.array + public setter', 'rclpy', setter, rdata)
    row('rclpy Image build: numpy_to_image (ours)', 'rclpy', lambda: ma.numpy_to_image(rgb, 'rgb8'), rdata)
    ours = ma.numpy_to_image(rgb, 'rgb8')
    row('rclpy serialize_message of it', 'rclpy', lambda: serialize_message(ours), rdata)
    rcloud = ma.points_to_pointcloud2(pts, cols)
    row('rclpy serialize_message 307200-pt cloud', 'rclpy', lambda: serialize_message(rcloud), rcloud.data)

    load = os.getloadavg()[0]
    print(f'msg_adapters benchmark, {W}x{H}; {platform.processor() or platform.machine()}, '
          f'{os.cpu_count()} CPUs, load average {load:.1f} at the end, numpy {np.__version__}, '
          f'median of {rep} runs (targets judged on the median)')
    print(f'{"operation":46s} {"family":8s} {"median ms":>9s} {"best ms":>8s} {"copy ms":>8s} '
          f'{"ratio":>7s}  target')
    for r in rows:
        verdict = '' if r['ok'] is None else ('ok' if r['ok'] else 'MISSED')
        print(f'{r["op"]:46s} {r["family"]:8s} {r["median_ms"]:9.3f} {r["best_ms"]:8.3f} '
              f'{r["plain_copy_ms"]:8.3f} {r["ratio"]:7.2f}  {r["target"] or ""} {verdict}')
    naive_ms = next(r['median_ms'] for r in rows if r['op'].startswith('rclpy Image build: naive'))
    ours_ms = next(r['median_ms'] for r in rows if r['op'].startswith('rclpy Image build: numpy_to_image'))
    print(f'rclpy Image build speed-up over naive ndarray assignment: {naive_ms / ours_ms:.0f}x')
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(dict(width=W, height=H, repeat=rep, cpus=os.cpu_count(), load_average=load,
                           numpy=np.__version__,
                           results=rows), f, indent=2)
    return 0 if all(r['ok'] is not False for r in rows) else 1


if __name__ == '__main__':
    sys.exit(main())
