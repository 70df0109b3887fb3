"""Exported backends against eager torch: the MAGP network's two big parts (aggregator, DPT
head) through ONNX Runtime and OpenVINO, on the node's case (2 views 640x480 RGB-D, one
thread), and the whole Reconstructor call with OpenVINO's parts swapped in.

    .venv/bin/python bench/bench_export.py [--threads 1] [--rounds 6] [--json out.json]

Both runtimes are benchmark-only dependencies (requirements-bench.txt); a missing one is
reported and skipped. The exported graphs come from the same modules (`model.py` stays the only
definition): torch.onnx.export for ONNX Runtime, openvino.convert_model for OpenVINO, traced on
the inputs the modules get inside a real call. OpenVINO runs bf16 on AMX cores by default, ONNX
Runtime's CPU provider fp32; eager torch is timed both ways. Parts are timed alone (inputs
captured from a call), then as they run inside the call, where the depth-prior helper thread
uses the second core; the call itself in alternating rounds (min and median of round medians).
The question: does an exported backend beat eager torch here?
"""
import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _benchutil as bu  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))


def median_ms(fn, n):
    import numpy as np
    for _ in range(3):
        fn()
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts) * 1000)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--threads', type=int, default=1)
    ap.add_argument('--rounds', type=int, default=6, help='alternating rounds of the whole call')
    ap.add_argument('--quick', action='store_true', help='fewer repeats')
    ap.add_argument('--json', metavar='PATH')
    args = ap.parse_args()
    n = 10 if args.quick else 30
    rounds = 3 if args.quick else args.rounds

    import numpy as np
    import torch
    torch.set_num_threads(args.threads)
    from magp_ros import Reconstructor
    from magp_ros.training.synth import sample_views, simulate_depth_sensor

    s = sample_views(seed=11, n_views=2, width=640, height=480, kind='tabletop')
    rng = np.random.default_rng(0)
    D = [simulate_depth_sensor(s['depth'][i], s['rgb'][i], rng, 'realistic', normal=s['normal'][i],
                               K=s['K'][i]) for i in range(2)]
    call_args = dict(K=list(s['K']), cam_to_world=list(s['cam_to_world']), depth=D, points=False)
    images = list(s['rgb'])

    fp32 = Reconstructor(num_threads=args.threads, bf16=False)
    torch_rec = Reconstructor(num_threads=args.threads)          # as shipped (bf16 on AMX)
    # the parts' inputs inside a real call
    cap = {}
    hooks = [fp32.model.aggregator.register_forward_hook(lambda m, a, o: cap.__setitem__('agg', a)),
             fp32.model.dpt_head.register_forward_hook(lambda m, a, o: cap.__setitem__('dpt', a))]
    fp32(images, **call_args)
    for h in hooks:
        h.remove()
    agg_in = cap['agg'][0].float().clone()
    taps, hp, wp, rgb, prior, swc = cap['dpt']
    dpt_in = tuple(t.float().clone() for t in (*taps, rgb, prior, swc))
    n_taps = len(taps)

    class Aggregator(torch.nn.Module):
        def __init__(self, a):
            super().__init__()
            self.a = a

        def forward(self, x):
            y, t = self.a(x)
            return (y, *t)

    class Head(torch.nn.Module):
        def __init__(self, h):
            super().__init__()
            self.h = h

        def forward(self, *a):
            return self.h(list(a[:n_taps]), hp, wp, *a[n_taps:])

    agg, head = Aggregator(fp32.model.aggregator).eval(), Head(fp32.model.dpt_head).eval()
    parts = {'aggregator': (agg, (agg_in,)), 'DPT head': (head, dpt_in)}
    load = bu.other_load()
    res = {p: {} for p in parts}
    notes = []
    with torch.no_grad():
        for p, (mod, x) in parts.items():
            res[p]['eager fp32'] = median_ms(lambda: mod(*x), n)
            with torch.autocast('cpu', dtype=torch.bfloat16):
                res[p]['eager bf16'] = median_ms(lambda: mod(*x), n)
            ref = mod(*x)[0].numpy()
            res[p]['_ref'] = ref

    # torch.compile (inductor, C++ codegen): the same modules, no export; needs a C++ compiler
    # at run time, which a robot's install may lack
    try:
        import shutil
        if shutil.which('g++') is None and shutil.which('c++') is None:
            raise RuntimeError('no C++ compiler')
        for p, (mod, x) in parts.items():
            t = time.perf_counter()
            cm = torch.compile(mod, dynamic=False)
            with torch.no_grad():
                cm(*x)
            res[p]['_compile_s'] = time.perf_counter() - t
            with torch.no_grad():
                res[p]['torch.compile fp32'] = median_ms(lambda: cm(*x), n)
                res[p]['_compile_diff'] = float(np.abs(cm(*x)[0].numpy() - res[p]['_ref']).max())
        notes.append(f'torch.compile (inductor) fp32, torch {torch.__version__}')
    except Exception as exc:  # noqa: BLE001 - a benchmark column: report why it is missing
        notes.append(f'torch.compile skipped: {type(exc).__name__}: {str(exc)[:200]}')

    try:
        import io
        import onnxruntime as ort
        so = ort.SessionOptions()
        so.intra_op_num_threads = args.threads
        so.inter_op_num_threads = 1
        for p, (mod, x) in parts.items():
            buf = io.BytesIO()
            with torch.no_grad():
                torch.onnx.export(mod, x, buf, dynamo=False, opset_version=17)
            sess = ort.InferenceSession(buf.getvalue(), so, providers=['CPUExecutionProvider'])
            feed = {i.name: a.numpy() for i, a in zip(sess.get_inputs(), x)}
            res[p]['ONNX Runtime fp32'] = median_ms(lambda: sess.run(None, feed), n)
            res[p]['_ort_diff'] = float(np.abs(sess.run(None, feed)[0] - res[p]['_ref']).max())
        notes.append(f'onnxruntime {ort.__version__}')
    except ImportError as exc:
        notes.append(f'ONNX Runtime skipped: {exc}')

    ov_rec = None
    try:
        import openvino as ov
        core = ov.Core()
        # pinning would tie OpenVINO's thread to a core the depth-prior helper also needs
        core.set_property('CPU', {'INFERENCE_NUM_THREADS': args.threads, 'ENABLE_CPU_PINNING': False})
        compiled = {}
        for p, (mod, x) in parts.items():
            t = time.perf_counter()
            with torch.no_grad():
                m = ov.convert_model(mod, example_input=x)
            req = core.compile_model(m, 'CPU').create_infer_request()
            compiled[p] = req
            res[p]['_ov_compile_s'] = time.perf_counter() - t
            feed = [a.numpy() for a in x]
            res[p]['OpenVINO'] = median_ms(lambda: req.infer(feed), n)
            res[p]['_ov_diff'] = float(np.abs(req.infer(feed)[0] - res[p]['_ref']).max())
        notes.append(f'openvino {ov.__version__}, inference precision '
                     f'{core.get_property("CPU", "INFERENCE_PRECISION_HINT")}')

        class OVAggregator(torch.nn.Module):
            def forward(self, x):
                r = compiled['aggregator']
                r.infer([x.float().numpy()])
                out = [torch.from_numpy(r.get_output_tensor(i).data.copy()) for i in range(1 + n_taps)]
                return out[0], out[1:]

        class OVHead(torch.nn.Module):
            def forward(self, taps_, hp_, wp_, *rest):
                r = compiled['DPT head']
                r.infer([a.float().contiguous().numpy() for a in (*taps_, *rest)])
                return tuple(torch.from_numpy(r.get_output_tensor(i).data.copy()) for i in range(2))

        ov_rec = Reconstructor(num_threads=args.threads)
        ov_rec.model.aggregator, ov_rec.model.dpt_head = OVAggregator(), OVHead()
    except ImportError as exc:
        notes.append(f'OpenVINO skipped: {exc}')

    # the parts as they run inside the call, and the call (alternating rounds)
    inside = {}

    def timed(rec, label):
        for name, attr in (('aggregator', 'aggregator'), ('DPT head', 'dpt_head')):
            mod = getattr(rec.model, attr)
            f = mod.forward

            def g(*a, _f=f, _k=(label, name), **k):
                t = time.perf_counter()
                out = _f(*a, **k)
                inside.setdefault(_k, []).append(time.perf_counter() - t)
                return out
            mod.forward = g

    timed(torch_rec, 'torch')
    recs = {'eager torch (shipped: bf16 autocast)': torch_rec}
    if ov_rec is not None:
        timed(ov_rec, 'OpenVINO')
        recs['OpenVINO parts'] = ov_rec
        d_t = torch_rec(images, **call_args)['depth']
        d_o = ov_rec(images, **call_args)['depth']
        d_f = fp32(images, **call_args)['depth']
        hole = ~np.isfinite(np.stack(D))
        notes.append(f'depth at the holes against fp32: eager bf16 max {np.abs(d_t[hole] / d_f[hole] - 1).max():.1e}, '
                     f'OpenVINO max {np.abs(d_o[hole] / d_f[hole] - 1).max():.1e}')
    calls = {k: [] for k in recs}
    for _ in range(rounds):
        for k, r in recs.items():
            calls[k].append(median_ms(lambda: r(images, **call_args), 8))
    label = bu.load_label(load)

    print(f'exported backends, 2 views 640x480 RGB-D (model input 192x144), {args.threads} thread(s) [{label}]')
    cols = ['eager fp32', 'eager bf16', 'torch.compile fp32', 'ONNX Runtime fp32', 'OpenVINO']
    print(f'{"part, alone (ms)":<22}' + ''.join(f'{c:>20}' for c in cols))
    for p in parts:
        print(f'{p:<22}' + ''.join(f'{res[p][c]:20.1f}' if c in res[p] else f'{"-":>20}' for c in cols))
    print('inside the call (ms):  ' + ', '.join(f'{lab} {name} {np.median(v) * 1000:.1f}'
                                                 for (lab, name), v in inside.items()))
    for k, v in calls.items():
        print(f'call, {k}: min {min(v):.1f} ms, median {np.median(v):.1f} ms ({rounds} rounds)')
    for p in parts:
        extra = [f'{k[1:]} {v:.2g}' for k, v in res[p].items() if k.startswith('_') and k != '_ref']
        print(f'  {p}: ' + ', '.join(extra))
    for line in notes:
        print('  ' + line)

    figures = []
    base = min(calls['eager torch (shipped: bf16 autocast)'])
    for k, v in calls.items():
        figures.append(bu.figure(f'Reconstructor call, {k} (2x640x480 RGB-D)', round(min(v), 1), 'ms', None, None,
                                 f'median {np.median(v):.1f} ms; {round(base / min(v), 2)}x eager'))
    for p in parts:
        for c in cols:
            if c in res[p]:
                figures.append(bu.figure(f'{p} alone, {c}', round(res[p][c], 1), 'ms'))
    if args.json:
        bu.write_json(args.json, dict(name='export', figures=figures, notes=notes, machine=bu.machine_info(),
                                      load=dict(load, label=label),
                                      details={p: {k: v for k, v in r.items() if k != '_ref'} for p, r in res.items()}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
