"""magp_replay on several bags (a fleet run): sets/s with 1 and 2 local workers (--jobs) and
with Ray on 2 CPUs, on the same bags, in one run.

    python bench/bench_fleet.py [--max-sets 60] [--quick] [--json out.json]

The bags: the shipped samples in a folder, tabletop_rgbd_2cam twice (two links; 2x320x240
RGB-D) and room_rgb_3cam in both storages (3x320x240 RGB, the room params), each stopped at
--max-sets sets, replayed as `magp_replay FOLDER -o OUT` does with magp_replay's defaults
(num_threads 0: one model thread per process on 2 cores):

- --jobs 1: one bag after another, one process (the baseline),
- --jobs 2: one bag after another, each bag's sets in 2 worker processes,
- --ray --ray-cpus 2: every bag a Ray task with 1 CPU (1 model thread), 2 at a time.

Each configuration runs in a fresh process. sets/s = sets processed / the fleet run's wall time
(loading the model for every bag included); for Ray, starting the local instance is timed on
its own and reported apart (a cluster is started once, not per run). Ratios are against --jobs
1 of the same run. Needs requirements-fleet.txt (make test installs it).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import pathlib
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _benchutil as bu  # noqa: E402

HERE = os.path.abspath(__file__)
ROOT = os.path.dirname(os.path.dirname(HERE))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)
BAGS = pathlib.Path(ROOT) / 'bags'
CONFIGS = (('jobs1', ['--jobs', '1']), ('jobs2', ['--jobs', '2']),
           ('ray2', ['--ray', '--ray-cpus', '2']))


def make_folder(d):
    d = pathlib.Path(d)
    d.mkdir()
    for name, src, params in (('tabletop_a', 'tabletop_rgbd_2cam', 'tabletop_rgbd_2cam'),
                              ('tabletop_b', 'tabletop_rgbd_2cam', 'tabletop_rgbd_2cam'),
                              ('room_mcap', 'room_rgb_3cam', 'room_rgb_3cam'),
                              ('room_sqlite3', 'room_rgb_3cam_sqlite3', 'room_rgb_3cam')):
        (d / name).symlink_to(BAGS / src, target_is_directory=True)
        (d / f'{name}.yaml').symlink_to(BAGS / f'{params}.yaml')
    return d


def worker(args):
    """One fleet run in this process; prints a JSON line."""
    from magp_ros import replay
    extra = dict(CONFIGS)[args.worker]
    init_s = None
    if args.worker.startswith('ray'):
        import ray
        t = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, object_store_memory=256 * 2**20)
        init_s = time.perf_counter() - t
    out = pathlib.Path(args.tmp) / f'out_{args.worker}'
    argv = [args.folder, '-o', str(out), '--overwrite', '--max-sets', str(args.max_sets),
            '-p', f'device={args.device}'] + extra
    buf = io.StringIO()
    t = time.perf_counter()
    with contextlib.redirect_stdout(buf):
        status = replay.main(argv)
    wall = time.perf_counter() - t
    s = json.loads((out / 'fleet_summary.json').read_text())
    print(json.dumps({'config': args.worker, 'status': status, 'sets': s['sets'], 'wall_s': wall,
                      'ray_init_s': init_s, 'bags': [
                          {k: e.get(k) for k in ('bag', 'status', 'sets', 'sets_per_s', 'wall_s')}
                          for e in s['bags']]}))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--max-sets', type=int, default=60, help='sets per bag at most')
    ap.add_argument('--quick', action='store_true', help='8 sets per bag (a smoke test)')
    ap.add_argument('--device', default='cpu')
    ap.add_argument('--json')
    ap.add_argument('--worker', help=argparse.SUPPRESS)
    ap.add_argument('--folder', help=argparse.SUPPRESS)
    ap.add_argument('--tmp', help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return worker(args)
    if args.quick:
        args.max_sets = 8

    load = bu.other_load()
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = make_folder(pathlib.Path(tmp) / 'bags')
        for name, _ in CONFIGS:
            runs[name] = bu.run_worker(HERE, ['--worker', name, '--folder', str(folder), '--tmp',
                                              tmp, '--max-sets', str(args.max_sets),
                                              '--device', args.device], timeout=3600)
    load_after = bu.other_load()
    label = bu.load_label(load if load['other_cores_busy'] >= load_after['other_cores_busy']
                          else load_after)
    base = runs['jobs1']
    rate = {k: r['sets'] / max(1e-9, r['wall_s']) for k, r in runs.items()}
    ray = runs['ray2']
    ray_with_init = ray['sets'] / max(1e-9, ray['wall_s'] + ray['ray_init_s'])
    n_bags = len(base['bags'])
    print(f'magp_replay fleet, {n_bags} sample bags, {base["sets"]} sets '
          f'(--max-sets {args.max_sets}), device {args.device} [{label}]')
    what = {'jobs1': '--jobs 1 (baseline)', 'jobs2': '--jobs 2', 'ray2': 'Ray, 2 CPUs'}
    for k, r in runs.items():
        print(f'  {what[k]:<20} {rate[k]:6.2f} sets/s  ({r["sets"]} sets, wall {r["wall_s"]:.1f} s'
              f', {rate[k] / max(1e-9, rate["jobs1"]):.2f}x the baseline)'
              + ('' if r['status'] in (0, None) else f'  exit {r["status"]}'))
    print(f'  Ray, with its start  {ray_with_init:6.2f} sets/s  (starting the local instance '
          f'{ray["ray_init_s"]:.1f} s, {ray_with_init / max(1e-9, rate["jobs1"]):.2f}x)')
    for k, r in runs.items():
        print(f'  per bag, {what[k]:<19} ' + ', '.join(
            f'{b["bag"]} {b["sets"]} sets {b["wall_s"]:.1f} s' for b in r['bags']))
    figures = [bu.figure(f'fleet sets/s, {what[k]}', round(rate[k], 2), 'sets/s', None, None,
                         f'{runs[k]["sets"]} sets in {n_bags} bags; '
                         f'{rate[k] / max(1e-9, rate["jobs1"]):.2f}x --jobs 1')
               for k in runs]
    figures.append(bu.figure('fleet sets/s, Ray 2 CPUs incl. starting Ray', round(ray_with_init, 2),
                             'sets/s', None, None, f'ray.init {ray["ray_init_s"]:.1f} s'))
    result = {'name': 'fleet', 'figures': figures, 'load': {'before': load, 'after': load_after},
              'machine': bu.machine_info(), 'details': runs}
    if args.json:
        bu.write_json(args.json, result)
    bad = [k for k, r in runs.items() if r['status'] != 0]
    return 1 if bad else 0


if __name__ == '__main__':
    sys.exit(main())
