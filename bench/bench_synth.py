"""Throughput of the synthetic data generator on one core: samples/s per kind and size.

    .venv/bin/python bench/bench_synth.py [-n 40] [--json out.json]

Target: >= 30 samples/s of 2 views at 128x96 (mixed kinds) on one core. The cores are shared,
so both wall-clock and this process's CPU-time rates are printed, with the load measured.
"""

import argparse
import os
import sys
import time

for _v in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_v, '1')

BENCH = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, BENCH)
sys.path.insert(0, os.path.dirname(BENCH))

import numpy as np  # noqa: E402

import _benchutil as bu  # noqa: E402
from magp_ros.training.synth import KINDS, sample_views, simulate_depth_sensor  # noqa: E402

TARGET = 30.0


def bench(n, views, width, height, kind):
    """samples/s by wall clock and by this process's CPU time."""
    sample_views(0, views, width, height, kind)  # warm up
    t, c = time.perf_counter(), time.process_time()
    for seed in range(1, n + 1):
        sample_views(seed, views, width, height, kind)
    return n / (time.perf_counter() - t), n / (time.process_time() - c)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('-n', type=int, default=40, help='samples per configuration')
    ap.add_argument('--json', metavar='PATH', help='also write the results as JSON')
    args = ap.parse_args()
    if hasattr(os, 'sched_setaffinity'):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})  # one core
    load = bu.other_load()
    print(f'one core, numpy single-threaded; load: {bu.load_label(load)}')
    print(f'{"kind":>9} {"views":>5} {"size":>8} {"wall/s":>8} {"cpu/s":>8}')
    rows = []
    for views, w, h in ((2, 128, 96), (4, 128, 96), (2, 256, 192), (2, 320, 240)):
        for kind in (None,) + KINDS:
            n = args.n if w == 128 else max(4, args.n // 4)
            wall, cpu = bench(n, views, w, h, kind)
            rows.append(dict(kind=kind or 'mixed', views=views, width=w, height=h,
                             wall_per_s=wall, cpu_per_s=cpu, n=n))
            print(f'{kind or "mixed":>9} {views:>5} {w:>4}x{h:<3} {wall:8.1f} {cpu:8.1f}')
    s = sample_views(0, 1, 128, 96)
    rng = np.random.default_rng(0)
    sensor = {}
    for mode in ('realistic', 'sparse', 'scanlines', 'dense'):
        t = time.perf_counter()
        for _ in range(50):
            simulate_depth_sensor(s['depth'][0], s['rgb'][0], rng, mode, normal=s['normal'][0],
                                  K=s['K'][0])
        sensor[mode] = (time.perf_counter() - t) / 50 * 1e3
        print(f'sensor {mode:>9} 128x96: {sensor[mode]:.2f} ms/view')
    load_after = bu.other_load()

    if args.json:
        main_row = rows[0]
        label = bu.load_label(load)
        figs = [bu.figure('target: samples/s, 2 views 128x96, mixed kinds, one core (wall)',
                          round(main_row['wall_per_s'], 1), 'samples/s', f'>= {TARGET:g}',
                          main_row['wall_per_s'] >= TARGET,
                          note=f'{label}; CPU-time rate {main_row["cpu_per_s"]:.1f}/s')]
        for r in rows[1:]:
            if r['kind'] == 'mixed':
                figs.append(bu.figure(
                    f'samples/s, {r["views"]} views {r["width"]}x{r["height"]}, mixed kinds',
                    round(r['wall_per_s'], 1), 'samples/s',
                    note=f'CPU-time rate {r["cpu_per_s"]:.1f}/s'))
        figs.append(bu.figure('depth sensor, realistic mode, 128x96', round(sensor['realistic'], 2),
                              'ms/view'))
        bu.write_json(args.json, dict(name='synth', figures=figs,
                                      details=dict(rows=rows, sensor_ms=sensor,
                                                   machine=bu.machine_info()),
                                      load=dict(before=load, after=load_after)))


if __name__ == '__main__':
    main()
