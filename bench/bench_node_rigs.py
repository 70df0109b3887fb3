"""magp_node per rig: the highest camera rate each rig sustains, as ros2_benchmark reports it.

    python bench/bench_node_rigs.py [--rigs rgbd,stereo,head_wrist,rgb3] [--size 640x480]
                                    [--seconds 12] [--spread-scenes 8] [--quick] [--json out.json]

Each rig runs `bench_node.py`'s graph (magp_node, a camera process, a receiver, over DDS with
the shared-memory profile) on its held synthetic scene. First flat out (the cameras faster
than the node can go), which bounds the rate; then at that rate on a 0.5 Hz grid, lowered
until the node drops at most 5 % of the sets it forms for a busy model (its own count over the
run, from /diagnostics). Reported per rig: that rate, the
stamp -> publish latency p50 / p95 there (magp/poses received), the node's CPU share
(100 % = one core) and its model stage.

A rig's rate on one scene need not be its rate on another: the RGB rigs' work grows with the
texture features find and the samples they give. So each RGB rig's Reconstructor call is
also timed on its held scene and on held-out scenes of every kind (`--spread-scenes`), one set
at a time, reported as the held scene's call against their p50 / p90 / max; then the rate is
searched again on the slowest of them, and the rig's target is judged there.

The rigs: two RGB-D cameras; a posed RGB stereo pair; posed head + wrist RGB; three posed
RGB cameras. RGB rigs publish image and camera info only: the node triangulates (or, for the
stereo pair, matches) their depth on every set.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import types

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _benchutil as bu  # noqa: E402
import bench_node as bn  # noqa: E402

LABELS = {'rgbd': '2 RGB-D cameras', 'stereo': 'posed RGB stereo pair',
          'head_wrist': 'posed head + wrist RGB', 'rgb3': '3 posed RGB cameras'}
# the live-rig targets (Hz sustained with <= 5 % dropped); RGB-D: no slower than before
TARGETS = {'stereo': 12.0, 'head_wrist': 5.0, 'rgb3': 4.0}
MAX_DROPPED = 0.05
FLAT_OUT_HZ = 20.0          # the node's min_frame_period (0.05 s) caps it at 20 sets/s


def run(rig, rate, opts, seed=None):
    a = types.SimpleNamespace(
        rig=rig, scene_seed=seed, cameras=bn.cameras(rig), size=opts.size, rate=rate, seconds=opts.seconds,
        warmup=opts.warmup, weights='', threads=0, queue_depth=0, sets_in_flight=opts.sets_in_flight,
        min_frame_period=0.05, shm=True, quick=False, depth_cameras=bn.depth_cameras(rig))
    res = bn.bench(a)
    d = res['details']
    return {'rate_in': rate, 'published_share': d['published_share'], 'dropped_share': d['dropped_share'],
            'out_hz': d['outputs_in_window'] / opts.seconds,
            'latency_ms': d['latency_poses_p50_p95_ms'], 'cpu_percent': d['cpu_mean_percent'],
            'model_ms': d['stages_ms_p50'].get('model'), 'load_label': res['load_label']}


def sustained(rig, opts, log, seed=None):
    """(highest rate with <= 5 % dropped or None, every run) on the rig's held scene, or on
    seed `seed`'s."""
    runs = [run(rig, FLAT_OUT_HZ, opts, seed)]
    log(f'{rig}: flat out {runs[0]["out_hz"]:.2f} sets/s')
    rate = math.floor(min(FLAT_OUT_HZ, runs[0]['out_hz']) * 2) / 2
    for _ in range(4):
        if rate < 0.5:
            break
        r = run(rig, rate, opts, seed)
        runs.append(r)
        dropped = 1.0 if r['dropped_share'] is None else r['dropped_share']
        log(f'{rig}: {rate:g} Hz in, {dropped:.1%} of the sets dropped')
        if dropped <= MAX_DROPPED:
            return r, runs
        rate = math.floor(rate * min(0.9, 1 - dropped) * 2) / 2
    return None, runs


def call_spread(rig, size, n):
    """The rig's Reconstructor call (ms, the best of two after a warm-up call, with the node's
    default model threads, one set at a time) on its held scene and on the first n held-out
    test scenes of any kind that draw the rig: (held ms, [(seed, ms)]), how much the rate
    hinges on the scene."""
    import time

    from magp_ros.engine.reconstructor import Reconstructor
    from magp_ros.pipeline import default_threads
    from magp_ros.training import seeds
    from magp_ros.training.synth import sample_views

    views = bn.RIGS[rig][0]
    w, h = size
    rec = Reconstructor(num_threads=default_threads())

    def call_ms(s):
        kw = dict(images=list(s['rgb']), K=list(s['K']), cam_to_world=list(s['cam_to_world']))
        rec(**kw)
        times = []
        for _ in range(2):
            t = time.perf_counter()
            rec(**kw)
            times.append(1e3 * (time.perf_counter() - t))
        return min(times)

    held = call_ms(bn.scene(w, h, rig))
    got, i = [], 0
    while len(got) < n and i < 50 * n:
        seed = seeds.TEST.seed(i)
        i += 1
        if bn.draws_rig(seed, rig):
            got.append((seed, call_ms(sample_views(seed, views, w, h))))
    return held, got


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--rigs', default='rgbd,stereo,head_wrist,rgb3')
    ap.add_argument('--size', default='640x480', help='image size WxH')
    ap.add_argument('--seconds', type=float, default=12.0, help='measured seconds a run')
    ap.add_argument('--warmup', type=float, default=6.0, help='seconds before measuring')
    ap.add_argument('--quick', action='store_true', help='short runs (smoke test)')
    ap.add_argument('--sets-in-flight', type=int, default=0,
                    help="node's sets_in_flight (0: its default)")
    ap.add_argument('--spread-scenes', type=int, default=8,
                    help='held-out scenes the RGB rigs\' calls are timed on (0: none)')
    ap.add_argument('--json', help='write the results here')
    opts = ap.parse_args()
    opts.size = tuple(int(v) for v in opts.size.lower().split('x'))
    rigs = [r for r in opts.rigs.split(',') if r]
    bad = sorted(set(rigs) - set(bn.RIGS))
    if bad:
        ap.error(f'--rigs: {bad} not in {sorted(bn.RIGS)}')
    if opts.quick:
        opts.seconds, opts.warmup = 6.0, 4.0
    w, h = opts.size
    F = bu.figure
    log = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    n_spread = 2 if opts.quick else opts.spread_scenes
    figures, details, labels, spread = [], {}, [], {}

    def rate_figures(name, best, runs, target, where=''):
        hz = None if best is None else best['rate_in']
        figures.append(F(f'{"target: " if target else ""}{name}: highest input rate, <= 5 % dropped',
                         hz, 'Hz', None if target is None else f'>= {target:g}',
                         None if target is None else (hz is not None and hz >= target),
                         note=f'{where}flat out {runs[0]["out_hz"]:.2f} sets/s'))
        if best is not None:
            p50, p95 = best['latency_ms']
            figures.append(F(f'{name}: latency stamp -> publish p50 / p95 at that rate',
                             None if p50 is None else f'{p50:.0f} / {p95:.0f}', 'ms'))
            figures.append(F(f'{name}: node CPU / model stage p50 at that rate',
                             f'{best["cpu_percent"] or 0:.0f} % / {best["model_ms"] or 0:.0f} ms', '',
                             note='100 % = one core'))

    for rig in rigs:
        name = f'{LABELS[rig]} {w}x{h}'
        target = TARGETS.get(rig)
        # an RGB rig's target holds on any scene: with the spread, it is judged on the slowest
        # held-out scene, not on the held one
        rgb = bn.RIGS[rig][1] is not None
        best, runs = sustained(rig, opts, log)
        details[rig] = runs
        labels += [r['load_label'] for r in runs]
        rate_figures(name, best, runs, None if rgb and n_spread else target)
        if not (rgb and n_spread):
            continue
        held, calls = call_spread(rig, opts.size, n_spread)
        ms = np.array([c for _, c in calls])
        seed, slow = calls[int(ms.argmax())]
        spread[rig] = {'held_ms': held, 'calls_ms': {str(k): v for k, v in calls}, 'slowest_seed': seed}
        p50, p90 = np.percentile(ms, [50, 90])
        figures.append(F(f'{name}: call on the held scene / on {len(ms)} held-out scenes p50 / p90 / max',
                         f'{held:.0f} / {p50:.0f} / {p90:.0f} / {slow:.0f}', 'ms', note='one set at a time'))
        best, runs = sustained(rig, opts, log, seed)
        details[f'{rig}@slowest'] = runs
        labels += [r['load_label'] for r in runs]
        rate_figures(f'{name}, slowest held-out scene', best, runs, target, where=f'scene seed {seed}; ')
    details['call_spread'] = spread
    res = {'name': 'node_rigs', 'figures': figures,
           'load_label': next((l for l in labels if l.startswith('UNDER LOAD')), labels[0] if labels else ''),
           'machine': bu.machine_info(), 'details': details}
    print(f'magp_node per rig ({res["load_label"]}):')
    print(bn.table(res))
    if opts.json:
        bu.write_json(opts.json, res)
    return 0


if __name__ == '__main__':
    sys.exit(main())
