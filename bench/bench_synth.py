"""Throughput of the synthetic data generator on one core: samples/s per kind and size."""

import argparse
import os
import time

os.environ.setdefault('OMP_NUM_THREADS', '1')

import numpy as np  # noqa: E402

from magp_ros.synth import KINDS, sample_views, simulate_depth_sensor  # noqa: E402


def bench(n, views, width, height, kind):
    """samples/s by wall clock and by this process's CPU time (the machine may be shared)."""
    sample_views(0, views, width, height, kind)  # warm up
    t, c = time.perf_counter(), time.process_time()
    for seed in range(1, n + 1):
        sample_views(seed, views, width, height, kind)
    return n / (time.perf_counter() - t), n / (time.process_time() - c)


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('-n', type=int, default=40, help='samples per configuration')
    args = ap.parse_args()
    print('one core (OMP_NUM_THREADS=1); wall = elapsed, cpu = this process only')
    print(f'{"kind":>9} {"views":>5} {"size":>8} {"wall/s":>8} {"cpu/s":>8}')
    for views, w, h in ((2, 128, 96), (4, 128, 96), (2, 256, 192)):
        for kind in (None,) + KINDS:
            n = args.n if w == 128 else max(4, args.n // 4)
            wall, cpu = bench(n, views, w, h, kind)
            print(f'{kind or "mixed":>9} {views:>5} {w:>4}x{h:<3} {wall:8.1f} {cpu:8.1f}')
    s = sample_views(0, 1, 128, 96)
    rng = np.random.default_rng(0)
    for mode in ('realistic', 'sparse', 'scanlines', 'dense'):
        t = time.perf_counter()
        for _ in range(50):
            simulate_depth_sensor(s['depth'][0], s['rgb'][0], rng, mode, normal=s['normal'][0],
                                  K=s['K'][0])
        print(f'sensor {mode:>9} 128x96: {(time.perf_counter() - t) / 50 * 1e3:.2f} ms/view')


if __name__ == '__main__':
    main()
