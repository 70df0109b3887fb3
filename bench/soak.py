"""Soak magp_node: a long steady stream, then an account of every frame sent.

    python bench/soak.py [--minutes 20] [--rate 15] [--size 320x240] [--resolution 0]
                         [--warmup 60] [--sample 5] [--no-shm] [--json out.json]

Three processes on a private ROS domain, real rclpy on rmw_fastrtps_cpp:
- magp_node (the installed executable), two cameras with extrinsics;
- a camera process (``test/test_node_rig.py`` run as a script: rgb8, depth and camera info
  per camera at --rate Hz, wall-clock stamps, the second camera 2 ms after the first); it
  starts only once the node subscribes to every input, so nothing is sent into the void;
- this process, subscribing to the outputs and /diagnostics and sampling the node's RSS.

All three use ``config/fastdds_shm.xml`` (README, "Large messages"), as a graph moving images
of this size should: with Fast DDS's default 0.5 MB shared-memory segment, two 320 x 240
RGB-D cameras lose about half their frames in transport before the node sees them (shown as
"not delivered (DDS)"; ``--no-shm`` to see it).

Printed: RSS over time and its growth after the warm-up, the node's queue sizes over time
(from /diagnostics: images waiting in the synchroniser per camera, the held set, the worker
slot, cached camera info / depth), and the account: frames sent per camera -> received by the
node -> synchronised into sets or unmatched -> sets published, dropped (model busy), skipped
(bad input) or in flight. The final check is that no frame and no set is unaccounted for in
the node's diagnostics. Exit code 0 only if every check passes (RSS growth < 5 %, queues not
growing, everything accounted for, the node exits cleanly).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
import _benchutil as bu  # noqa: E402
from bench_node import Receiver, claim_domain, graph_env, node_command, stop_run  # noqa: E402
from magp_ros.params import Params  # noqa: E402

RIG = os.path.join(ROOT, 'test', 'test_node_rig.py')
CAMERAS = ['cam0', 'cam1']
SEED, KIND = 1, 'tabletop'
RSS_GROWTH_LIMIT = 0.05
# The node's queues are bounded by construction (magp_ros.assembler.InputAssembler):
QUEUE_BOUNDS = {'sync': 10, 'held': 1, 'worker': Params().queue_depth,
                'cached': 30 * 2 * len(CAMERAS)}


def write_params(path, size):
    """Params with the extrinsics of the scene the camera process publishes."""
    sys.path.insert(0, os.path.join(ROOT, 'test'))
    from test_node_rig import write_params as write
    from magp_ros.training.synth import sample_views
    import pathlib
    w, h = size
    scene = sample_views(seed=SEED, n_views=len(CAMERAS), width=w, height=h, kind=KIND)
    return write(pathlib.Path(path), CAMERAS, scene)


def queues(values):
    """Queue sizes from one diagnostics message (None where the node does not report it)."""
    def get(key):
        try:
            return int(values[key])
        except (KeyError, ValueError):
            return None
    out = {f'sync {c}': get(f'queue sync {c}') for c in CAMERAS}
    out.update(held=get('queue held set'), worker=get('queue worker'),
               cached=get('queue cached inputs'), in_flight=get('sets in flight'))
    return out


def account(values, frames_sent):
    """The final account from the node's last diagnostics and the camera process's count."""
    n = {k: int(v) for k, v in values.items() if k.startswith(('received ', 'sets ',
                                                                 'images unmatched ', 'queue '))}
    sets = {k: n[f'sets {k}'] for k in ('synchronised', 'published', 'dropped (model busy)',
                                        'skipped (bad input)', 'in flight')}
    sets['unaccounted'] = sets['synchronised'] - (
        sets['published'] + sets['dropped (model busy)'] + sets['skipped (bad input)'] +
        sets['in flight'])
    per_camera = {}
    for c in CAMERAS:
        received = n[f'received /{c}/image_raw']
        row = {
            'sent': frames_sent,
            'received': received,
            'not delivered (DDS)': frames_sent - received,
            'in a set': sets['synchronised'] + n['queue held set'],
            'unmatched (sync)': n[f'images unmatched {c}'],
            'queued (sync)': n[f'queue sync {c}'],
        }
        row['unaccounted'] = received - (row['in a set'] + row['unmatched (sync)'] +
                                         row['queued (sync)'])
        per_camera[c] = row
    return {'sets': sets, 'images': per_camera}


def _median(xs):
    xs = sorted(xs)
    return xs[len(xs) // 2] if xs else None


def soak(args):
    import psutil

    domain, lock = claim_domain()
    env = graph_env(domain, args.shm)
    load_before = bu.other_load(1.0)
    tmp = tempfile.mkdtemp(prefix='magp_soak_')
    params = write_params(os.path.join(tmp, 'params.yaml'), args.size)
    node_args = ['--ros-args', '--params-file', str(params), '-p',
                 f'num_threads:={args.threads}', '-p', f'resolution:={args.resolution}']
    if args.weights:
        node_args += ['-p', f'weights:={args.weights}']
    log_path = os.path.join(tmp, 'magp_node.log')
    node_log = open(log_path, 'wb')
    node = subprocess.Popen(node_command() + node_args, env=env, stdout=node_log,
                            stderr=subprocess.STDOUT)
    rx = Receiver()
    cams = None
    seconds = args.minutes * 60.0
    samples = []   # (seconds since the first frame, RSS MB, CPU %, queue sizes)
    cam_report = {}
    try:
        deadline = time.monotonic() + args.startup_timeout
        while not rx.connected():
            if node.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f'magp_node did not come up:\n{open(log_path).read()}')
            time.sleep(0.2)
        w, h = args.size
        cams = subprocess.Popen(
            [sys.executable, RIG, '--cameras', ','.join(CAMERAS), '--seed', str(SEED),
             '--kind', KIND, '--size', f'{w}x{h}', '--rate', str(args.rate),
             '--seconds', str(seconds)], env=env, stdout=subprocess.PIPE, text=True)
        first = json.loads(cams.stdout.readline() or '{}')
        if 'first_stamp' not in first:
            raise RuntimeError('camera process found no subscriber')
        t0 = time.monotonic()
        proc = psutil.Process(node.pid)
        proc.cpu_percent(None)
        next_print = 0.0
        print(f'soak: {len(CAMERAS)} cameras {w}x{h} at {args.rate:g} Hz for {args.minutes:g} min'
              f' (warm-up {args.warmup:g} s); node model input resolution '
              f'{args.resolution or "default"}', flush=True)
        print(f'{"t (s)":>7} {"RSS MB":>7} {"CPU %":>6}  queues: ' +
              ' '.join(f'{"sync " + c:>10}' for c in CAMERAS) +
              f' {"held":>5} {"worker":>6} {"cached":>6} {"in flight":>9}   published  dropped',
              flush=True)
        while cams.poll() is None:
            time.sleep(args.sample)
            t = time.monotonic() - t0
            with rx.lock:
                last = rx.diag[-1][1] if rx.diag else {}
            q = queues(last)
            samples.append((t, proc.memory_info().rss / 2**20, proc.cpu_percent(None), q))
            if t >= next_print:
                next_print += 60.0 if seconds > 300 else 10.0
                print(f'{t:7.0f} {samples[-1][1]:7.1f} {samples[-1][2]:6.0f}          ' +
                      ' '.join(f'{str(q[f"sync {c}"]):>10}' for c in CAMERAS) +
                      f' {str(q["held"]):>5} {str(q["worker"]):>6} {str(q["cached"]):>6} '
                      f'{str(q["in_flight"]):>9}   {last.get("sets published", "-"):>9}  '
                      f'{last.get("sets dropped (model busy)", "-"):>7}', flush=True)
        out = cams.stdout.read().strip().splitlines()
        cam_report = json.loads(out[-1]) if out else {}
        # Let the node finish what is in flight, then take its final account.
        idle_deadline = time.monotonic() + 60
        final = {}
        while time.monotonic() < idle_deadline:
            time.sleep(1.0)
            with rx.lock:
                final = rx.diag[-1][1] if rx.diag else {}
                stamp_ok = rx.diag and rx.diag[-1][0] > time.time_ns() - 1.5e9
            if stamp_ok and final.get('sets in flight') == '0' and \
                    final.get('queue held set') == '0':
                break
        time.sleep(1.0)  # outputs of the last set still on their way
        load_after = bu.other_load(1.0)
    finally:
        node_rc = stop_run(cams, node, rx, node_log, lock, timeout=60)

    with rx.lock:
        outputs_received = len(rx.arrivals['magp/points'])
        diag = list(rx.diag)
    log = open(log_path, errors='replace').read()
    frames_sent = int(cam_report.get('frames_sent', 0))
    acct = account(final, frames_sent)

    # RSS growth after the warm-up: the medians of its first and last tenth (>= 3 samples each).
    after = [s for s in samples if s[0] >= args.warmup]
    k = max(3, len(after) // 10)
    rss_start = _median([s[1] for s in after[:k]])
    rss_end = _median([s[1] for s in after[-k:]])
    growth = (rss_end - rss_start) / rss_start if rss_start else None
    # Queues: within their bounds at every sample, and no trend: the mean over the last third
    # at most one above the mean over the first third (after warm-up).
    third = max(1, len(after) // 3)
    qmean_first, qmean_last, qmax, over, growing = {}, {}, {}, [], []
    for key in (after[0][3] if after else {}):
        vals = [s[3][key] for s in after if s[3][key] is not None]
        first_vals = [s[3][key] for s in after[:third] if s[3][key] is not None]
        last_vals = [s[3][key] for s in after[-third:] if s[3][key] is not None]
        if not (vals and first_vals and last_vals):
            over.append(f'{key} (not reported)')
            continue
        qmax[key] = max(vals)
        qmean_first[key] = round(sum(first_vals) / len(first_vals), 2)
        qmean_last[key] = round(sum(last_vals) / len(last_vals), 2)
        bound = 2 if key == 'in_flight' else QUEUE_BOUNDS[key.split()[0]]
        if qmax[key] > bound:
            over.append(key)
        if qmean_last[key] > qmean_first[key] + 1.0:
            growing.append(key)
    queues_ok = bool(after) and not over and not growing
    unaccounted_images = sum(r['unaccounted'] for r in acct['images'].values())
    accounted = (acct['sets']['unaccounted'] == 0 and unaccounted_images == 0 and
                 all(0 <= r['not delivered (DDS)'] for r in acct['images'].values()))
    clean_exit = node_rc == 0 and 'Traceback' not in log
    checks = {
        f'RSS growth after warm-up < {RSS_GROWTH_LIMIT:.0%}':
            growth is not None and growth < RSS_GROWTH_LIMIT,
        'queue sizes bounded and not growing': queues_ok,
        'no dropped set unaccounted for in diagnostics': accounted,
        'node exits cleanly (SIGINT -> 0, no traceback)': clean_exit,
    }
    load_label = bu.load_label(load_before if load_before['other_cores_busy'] >= load_after[
        'other_cores_busy'] else load_after)
    F = bu.figure
    s = acct['sets']
    figures = [
        F('soak length', round(seconds / 60, 2), 'min',
          note=f'{len(CAMERAS)} cameras {args.size[0]}x{args.size[1]} at {args.rate:g} Hz, '
               f'model input {args.resolution or "default"}, Fast DDS '
               f'{"config/fastdds_shm.xml" if args.shm else "defaults"}'),
        F(f'target: node RSS growth after {args.warmup:g} s warm-up',
          None if growth is None else round(100 * growth, 2), '%', '< 5',
          checks[f'RSS growth after warm-up < {RSS_GROWTH_LIMIT:.0%}'],
          note=f'{rss_start:.0f} -> {rss_end:.0f} MB' if rss_start else ''),
        F('node RSS max', round(max(x[1] for x in samples)) if samples else None, 'MB'),
        F('target: queue sizes bounded, not growing', 'ok' if queues_ok else 'FAIL', '', 'ok',
          queues_ok, note=f'max {qmax}; mean first / last third {qmean_first} / {qmean_last}'),
        F('frames sent per camera', frames_sent, ''),
        F('sets synchronised / published / dropped (model busy) / skipped / in flight',
          f'{s["synchronised"]} / {s["published"]} / {s["dropped (model busy)"]} / '
          f'{s["skipped (bad input)"]} / {s["in flight"]}'),
        F('target: frames and sets unaccounted for in diagnostics',
          s['unaccounted'] + unaccounted_images, '', '0', accounted,
          note='; '.join(f'{c}: ' + ', '.join(f'{k} {v}' for k, v in r.items())
                         for c, r in acct['images'].items())),
        F('outputs received by a subscriber / sets published',
          f'{outputs_received} / {s["published"]}'),
        F('node exit', node_rc, '', '0', clean_exit),
    ]
    return {
        'name': 'soak',
        'figures': figures,
        'checks': checks,
        'passed': all(checks.values()),
        'load_label': load_label,
        'load': {'before': load_before, 'after': load_after},
        'machine': bu.machine_info(),
        'details': {
            'config': {'cameras': CAMERAS, 'size': list(args.size), 'rate_hz': args.rate,
                       'minutes': args.minutes, 'warmup_s': args.warmup,
                       'resolution': args.resolution, 'threads': args.threads,
                       'shm_profile': args.shm,
                       'weights': args.weights or 'shipped'},
            'camera_process': cam_report,
            'account': acct,
            'rss_growth': growth, 'rss_start_mb': rss_start, 'rss_end_mb': rss_end,
            'queues_max': qmax, 'queues_mean_first_third': qmean_first,
            'queues_mean_last_third': qmean_last, 'queues_over_bound': over,
            'queues_growing': growing,
            'samples': [{'t': t, 'rss_mb': r, 'cpu_percent': c, 'queues': q}
                        for t, r, c, q in samples],
            'final_diagnostics': final,
            'diagnostics_received': len(diag),
            'outputs_received': outputs_received,
            'node_exit_code': node_rc,
            'node_log_tail': log[-4000:],
        },
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--minutes', type=float, default=20.0, help='length of the stream')
    ap.add_argument('--rate', type=float, default=15.0, help='camera frame rate (Hz)')
    ap.add_argument('--size', default='320x240', help='image size WxH')
    ap.add_argument('--resolution', type=int, default=0,
                    help="node's model input width (0: the model's default)")
    ap.add_argument('--threads', type=int, default=1, help="node's num_threads")
    ap.add_argument('--weights', default='', help="node's weights (default: shipped)")
    ap.add_argument('--warmup', type=float, default=60.0,
                    help='seconds before RSS growth is measured')
    ap.add_argument('--sample', type=float, default=5.0, help='seconds between samples')
    ap.add_argument('--startup-timeout', type=float, default=600.0,
                    help='seconds the node may take to come up (a starved CPU is slow)')
    ap.add_argument('--shm', action=argparse.BooleanOptionalAction, default=True,
                    help='all three processes use config/fastdds_shm.xml (default: yes)')
    ap.add_argument('--json', help='write the results here')
    args = ap.parse_args()
    args.size = tuple(int(v) for v in args.size.lower().split('x'))
    res = soak(args)
    print(f'\nmagp_node soak ({res["load_label"]}):')
    for f in res['figures']:
        ok = '' if f['pass'] is None else ('  PASS' if f['pass'] else '  FAIL')
        v = '-' if f['value'] is None else f'{f["value"]} {f["unit"]}'.strip()
        print(f'  {f["name"].removeprefix("target: ")}: {v}{ok}'
              + (f'  ({f["note"]})' if f['note'] else ''))
    if args.json:
        bu.write_json(args.json, res)
    return 0 if res['passed'] else 1


if __name__ == '__main__':
    sys.exit(main())
