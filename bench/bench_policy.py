"""Cost of MAGP geometry tokens inside a policy, on CPU: MetricGrounding on L=64 policy tokens
against 2 views of tokens, next to a bare policy layer; and the message -> torch conversion
TokenSubscriber does per message.

    .venv/bin/python bench/bench_policy.py [--threads 1] [--repeat 300] [--json out.json]

'bare': one pre-norm transformer layer of the policy (self-attention + MLP, d=dp, 8 heads) on
(1, 64, dp). 'grounded': the same layer followed by MetricGrounding(dp, C, 8) reading
(1, 2, T, C) tokens of the shipped model's size. Added = median(grounded) - median(bare).
'cached': the tokens projected once (MetricGrounding.memory), as a policy taking several steps
per observation does. Each figure is also given as thread CPU time, the honest number when
the cores are shared (wall time then includes waiting for another process).
"""
import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _benchutil as bu  # noqa: E402

TARGET_MS = 2.0


def time_it(fn, repeat, warmup=20):
    """Wall-clock stats, plus 'cpu_median': this thread's CPU time (ms), which other processes
    on shared cores inflate far less than wall time (with 1 torch thread all work is here)."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.thread_time()
        fn()
        cpu.append(time.thread_time() - c)
        wall.append(time.perf_counter() - t)
    out = bu.stats_ms(wall)
    out['cpu_median'] = bu.stats_ms(cpu)['median']
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--threads', type=int, default=1)
    ap.add_argument('--repeat', type=int, default=300)
    ap.add_argument('--quick', action='store_true', help='fewer repeats')
    ap.add_argument('--json', metavar='PATH', help='also write the results as JSON')
    args = ap.parse_args()
    repeat = 60 if args.quick else args.repeat

    import numpy as np
    import torch
    torch.set_num_threads(args.threads)
    import msg_adapters
    from magp_ros.policy import MetricGrounding
    from magp_ros.engine.model import MAGPConfig
    from magp_ros.engine.reconstructor import DEFAULT_RESOLUTION

    cfg = MAGPConfig()
    w = DEFAULT_RESOLUTION
    h = int(round(w / (4 / 3) / cfg.patch)) * cfg.patch
    T, C, V, L = 1 + (w // cfg.patch) * (h // cfg.patch), cfg.dim + 4, 2, 64

    load = bu.other_load()
    rows, figures, details = [], [], {}
    torch.manual_seed(0)
    # the default inner width (dim_head = dp / heads) grows the projections with dp; a wide
    # policy can keep them narrow with dim_head (inner width heads x dim_head)
    for dp, dim_head in ((256, None), (512, None), (1024, None), (1024, 32)):
        tag = f'dp={dp}' + (f', dim_head={dim_head}' if dim_head else '')
        layer = torch.nn.TransformerEncoderLayer(dp, 8, 4 * dp, dropout=0.0, batch_first=True, norm_first=True).eval()
        ground = MetricGrounding(dp, C, heads=8, dim_head=dim_head).eval()
        with torch.no_grad():
            ground.to_out.weight.normal_(0, 0.02)     # a trained layer, not the zero init
        h_vl, h_geo = torch.randn(1, L, dp), torch.randn(1, V, T, C)
        mask = torch.ones(1, V, dtype=torch.bool)
        with torch.inference_mode():
            bare = time_it(lambda: layer(h_vl), repeat)
            grounded = time_it(lambda: ground(layer(h_vl), h_geo, mask), repeat)
            alone = time_it(lambda: ground(h_vl, h_geo, mask), repeat)
            mem = ground.memory(h_geo, mask)
            cached = time_it(lambda: ground(h_vl, mem), repeat)
            project = time_it(lambda: ground.memory(h_geo, mask), repeat)
        added = grounded['median'] - bare['median']
        details[tag] = dict(bare=bare, grounded=grounded, grounding_alone=alone, grounding_cached=cached,
                            memory=project)
        rows.append((tag, bare, grounded, alone, cached, added))
        note = (f'bare layer {bare["median"]:.2f} ms, grounded {grounded["median"]:.2f} ms (p95 {grounded["p95"]:.2f}); '
                f'{args.threads} thread(s)')
        figures.append(bu.figure(f'MetricGrounding added (wall), L={L}, {V}x{T}x{C} tokens, {tag}', round(added, 3),
                                 'ms', f'<= {TARGET_MS} ms', added <= TARGET_MS, note))
        figures.append(bu.figure(f'MetricGrounding alone (thread CPU), {tag}', round(alone['cpu_median'], 3), 'ms',
                                 f'<= {TARGET_MS} ms', alone['cpu_median'] <= TARGET_MS,
                                 f'wall {alone["median"]:.2f} ms, p95 {alone["p95"]:.2f} ms'))
        figures.append(bu.figure(f'MetricGrounding, tokens projected once (thread CPU), {tag}',
                                 round(cached['cpu_median'], 3), 'ms', None, None,
                                 f'memory() {project["cpu_median"]:.2f} ms once per token message'))

    # message -> torch, as TokenSubscriber does it (parse + own copy)
    tokens = np.random.default_rng(0).standard_normal((V, T, C)).astype(np.float32)
    msg = msg_adapters.tokens_to_msg(tokens)
    conv = time_it(lambda: torch.from_numpy(np.array(msg_adapters.tokens_from_msg(msg), copy=True)), repeat)
    details['tokens_from_msg_to_torch'] = conv
    figures.append(bu.figure(f'tokens message -> torch ({V}x{T}x{C})', round(conv['median'], 3), 'ms', None, None,
                             f'p95 {conv["p95"]:.3f} ms'))

    label = bu.load_label(load)
    print(f'MetricGrounding on CPU, {args.threads} thread(s), L={L} policy tokens, {V} views x {T} tokens x {C} ch '
          f'[{label}]')
    print(f'{"dp":>20} {"bare layer":>22} {"+ grounding":>22} {"added":>7} | {"grounding alone":>22} {"cached K/V":>11}'
          f' {"memory()":>9}   (ms; median wall (p95), [thread CPU])')
    for tag, bare, grounded, alone, cached, added in rows:
        mem_cpu = details[tag]['memory']['cpu_median']
        cell = lambda r: f'{r["median"]:6.2f} ({r["p95"]:6.2f}) [{r["cpu_median"]:5.2f}]'  # noqa: E731
        print(f'{tag:>20} {cell(bare):>22} {cell(grounded):>22} {added:7.2f} | {cell(alone):>22} '
              f'[{cached["cpu_median"]:5.2f}]    [{mem_cpu:5.2f}]')
    print(f'target: MetricGrounding adds <= {TARGET_MS} ms')
    print(f'tokens message -> torch: {conv["median"]:.3f} ms (p95 {conv["p95"]:.3f})')
    if args.json:
        bu.write_json(args.json, dict(name='policy', figures=figures, details=details,
                                      load=dict(load, label=label), machine=bu.machine_info()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
