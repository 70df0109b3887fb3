"""The peer: Depth Anything 3 Small on the same input and cores as MAGP's benchmark.

    python bench/bench_peer.py [--json out.json] [--threads N] [--quick]

DA3-Small is built offline from the `depth-anything-3` package's own config
(`configs/da3-small.yaml`) and classes (DinoV2 ViT-S/14 backbone with cross-view attention,
DualDPT head, camera decoder), with random weights: nothing is downloaded, and the cost of a
forward does not depend on the weight values. Input: 2 views of 280x280 (a multiple of its
patch 14), the tensor its network takes (B, V, 3, H, W); its own preprocessing is not timed,
so the figure is the network alone (MAGP's comparison figure includes its whole
Reconstructor call: the comparison is conservative for MAGP).

`make bench` installs the package with `pip install --no-deps` from requirements-bench.txt;
it is a benchmark-only dependency.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _benchutil as bu  # noqa: E402

HERE = os.path.abspath(__file__)
VIEWS, SIDE = 2, 280


def build_da3_small():
    """DepthAnything3Net for 'da3-small', from the package's config, random weights."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                 # omegaconf resolver deprecation notice
        from depth_anything_3.cfg import create_object, load_config
        from depth_anything_3.registry import MODEL_REGISTRY
    cfg = load_config(MODEL_REGISTRY["da3-small"])
    return create_object(cfg).eval()


def worker(spec):
    import torch

    torch.set_num_threads(spec["threads"])
    torch.set_num_interop_threads(1)
    from importlib.metadata import version

    torch.manual_seed(0)
    model = build_da3_small()
    x = torch.rand(1, VIEWS, 3, SIDE, SIDE)
    dtype = spec["dtype"]

    def f():
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == "bf16"):
            return model(x)

    out = f()
    shapes = {k: list(v.shape) for k, v in out.items() if hasattr(v, "shape")}
    ts = []
    t_end = time.perf_counter() + spec["max_s"]
    for _ in range(spec["iters"]):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
        if time.perf_counter() > t_end and len(ts) >= 3:
            break
    peak = bu.peak_rss_mb()
    from torch.utils.flop_counter import FlopCounterMode

    fc = FlopCounterMode(display=False)
    with fc:
        f()
    st = bu.stats_ms(ts)
    flops = int(fc.get_total_flops())
    return {
        "model": "Depth Anything 3 Small (DepthAnything3Net, configs/da3-small.yaml, random weights)",
        "package": f"depth-anything-3=={version('depth-anything-3')}",
        "params_m": sum(p.numel() for p in model.parameters()) / 1e6,
        "input": [1, VIEWS, 3, SIDE, SIDE],
        "outputs": shapes,
        "dtype": dtype,
        "forward_ms": st,
        "flops": flops,
        "gflops_per_s": flops / (st["median"] * 1e-3) / 1e9,
        "peak_rss_mb": peak,
        "threads": torch.get_num_threads(),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", help="write the results here (the format run_all collects)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: all cores)")
    ap.add_argument("--iters", type=int, default=None)
    ap.add_argument("--quick", action="store_true", help="tiny iteration counts (smoke test)")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--spec", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(json.loads(args.spec)), default=float))
        return 0

    threads = args.threads or os.cpu_count()
    iters = args.iters or (2 if args.quick else 15)
    load_before = bu.other_load(0.5 if args.quick else 1.5)
    runs, errors = {}, {}
    from magp_ros.engine.reconstructor import cpu_has_bf16

    # bf16 only where the CPU has bf16 instructions (elsewhere torch emulates it, and neither
    # model would be run in it)
    for dtype in ("fp32", "bf16") if cpu_has_bf16() else ("fp32",):
        spec = {"threads": threads, "iters": iters, "dtype": dtype, "max_s": 20 if args.quick else 90}
        try:
            runs[dtype] = bu.run_worker(HERE, ["--worker", "--spec", json.dumps(spec)], 900)
        except Exception as e:  # noqa: BLE001 - a peer that cannot run is reported, not invented
            errors[dtype] = str(e)[-1500:]
    load_after = bu.other_load(0.5 if args.quick else 1.5)
    load = max(load_before, load_after, key=lambda x: x["other_cores_busy"])
    F = []
    for dtype, r in runs.items():
        F.append(bu.figure(f"DA3-Small forward, {VIEWS}x{SIDE}x{SIDE}, {dtype}: median / p95",
                           f"{r['forward_ms']['median']:.0f} / {r['forward_ms']['p95']:.0f}", "ms",
                           note=f"{r['params_m']:.1f}M params, {r['flops'] / 1e9:.1f} GFLOP, "
                                f"{r['gflops_per_s']:.0f} GFLOP/s, peak RSS {r['peak_rss_mb']:.0f} MB"))
    for dtype, e in errors.items():
        F.append(bu.figure(f"DA3-Small forward, {dtype}", None, "", note=f"failed: {e.splitlines()[-1] if e else '?'}"))
    res = {"name": "peer", "load": load, "load_label": bu.load_label(load), "figures": F,
           "details": {"runs": runs, "errors": errors, "threads": threads, "iters": iters},
           "machine": bu.machine_info(), "quick": bool(args.quick)}
    print(f"peer benchmark ({res['load_label']}, {threads} threads)")
    for f in F:
        print(f"  {f['name']}: {f['value']} {f['unit']}  [{f['note']}]")
    if args.json:
        bu.write_json(args.json, res)
    return 0 if runs else 1


if __name__ == "__main__":
    sys.exit(main())
