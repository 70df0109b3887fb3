"""Run every benchmark in bench/ in one go and collect the figures (what `make bench` runs).

    python bench/run_all.py [--quick] [--threads N] [--out bench/results] [--readme README.md]
                            [--only model,peer,...]

Each benchmark is a script `bench/bench_<name>.py` run as its own process with
`--json PATH`; it writes the format described in bench/_benchutil.py (a list of figures, each
with an optional target and pass/fail, plus raw details). A script that does not exist yet is
reported as missing, one that fails as failed (with the end of its error output), one that
ran but wrote no JSON as such: run_all never makes up a figure.

Writes <out>/bench.json (everything, with date, CPU and load), <out>/bench.md (the markdown
tables the README includes) and <out>/cost_curve.png (from bench_model), and replaces the
block between `<!-- bench:begin -->` and `<!-- bench:end -->` in the README with bench.md.

The cores are shared: every script measures what else was running and its figures are
labelled 'quiet' or 'UNDER LOAD'. All benchmarks run in one invocation so that ratios (MAGP
against the peer, achieved against the matmul ceiling) are taken under the same conditions.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _benchutil as bu  # noqa: E402

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)

# name, what it covers; order = run order (the model and its peer back to back)
SUITE = [
    ("model", "MAGP forward: time, RSS, FLOPs vs the matmul ceiling, cost curve, bf16"),
    ("peer", "Depth Anything 3 Small on the same input"),
    ("export", "ONNX Runtime and OpenVINO against eager torch (the network's parts, the call)"),
    ("adapters", "msg_adapters conversions vs plain numpy copies"),
    ("node", "magp_node end to end over DDS: rate, latency per stage"),
    ("node_rigs", "magp_node per rig (RGB-D, stereo pair, head + wrist, 3 RGB): highest sustained camera rate"),
    ("replay", "magp_replay: sets/s on the sample bag"),
    ("fleet", "magp_replay on several bags: --jobs 1 and 2 against Ray with 2 CPUs"),
    ("synth", "synthetic data generator throughput"),
    ("policy", "policy token consumer"),
    ("dds", "Fast DDS: 5 MB messages between two processes, default vs shared-memory profile"),
]


def script_options(script):
    """The options a benchmark script's --help lists (--quick and --threads are passed on only
    to the scripts that have them)."""
    try:
        p = subprocess.run([sys.executable, script, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return set()
    return {w.strip(",[]") for w in p.stdout.split() if w.startswith("--")}


def run_streaming(cmd, timeout):
    """Run cmd; its stderr (progress) goes to our stderr as it comes and is kept, its stdout is
    kept. -> (exit code or 'timeout', stdout, stderr)."""
    import threading

    # own process group, so a timeout also ends the script's worker processes
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    out, err = [], []

    def pump():
        for line in p.stderr:
            err.append(line)
            sys.stderr.write("   " + line)
            sys.stderr.flush()

    threads = [threading.Thread(target=pump, daemon=True),
               threading.Thread(target=lambda: out.append(p.stdout.read()), daemon=True)]
    for t in threads:
        t.start()
    import signal

    try:
        rc = p.wait(timeout=timeout)
    except KeyboardInterrupt:
        os.killpg(p.pid, signal.SIGINT)      # not in our process group: pass Ctrl-C on
        p.wait()
        raise
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        rc = "timeout"
        err.append(f"timed out after {timeout} s\n")
    for t in threads:
        t.join(5)
    return rc, "".join(out), "".join(err)


def run_one(name, args, tmpdir):
    script = os.path.join(BENCH, f"bench_{name}.py")
    rec = {"name": name, "script": os.path.relpath(script, ROOT)}
    if not os.path.isfile(script):
        rec["status"] = "missing"
        return rec
    out = os.path.join(tmpdir, f"{name}.json")
    cmd = [sys.executable, script, "--json", out]
    opts = script_options(script)
    if args.quick and "--quick" in opts:
        cmd.append("--quick")
    if args.threads and "--threads" in opts:
        cmd += ["--threads", str(args.threads)]
    if name == "model":
        cmd += ["--png", os.path.join(args.out, "cost_curve.png")]
    rec["load_before"] = bu.other_load(1.0)
    t = time.perf_counter()
    print(f"== {name}: {' '.join(os.path.relpath(c, ROOT) if c.startswith(ROOT) else c for c in cmd[1:])}", flush=True)
    rc, so, se = run_streaming(cmd, args.timeout)
    rec["wall_s"] = round(time.perf_counter() - t, 1)
    rec["stdout_tail"] = so[-4000:]
    sys.stdout.write(so[-6000:])
    rec["exit_code"] = rc
    if os.path.isfile(out):
        with open(out) as f:
            rec["result"] = json.load(f)
        # a non-zero exit with results usually means a missed target; the figures say which
        rec["status"] = "ok"
    elif rc == 0:
        rec["status"] = "ran, wrote no JSON"
    elif rc == 2 and "unrecognized arguments: --json" in se:
        # no --json option yet: keep what it prints (as text, never parsed into figures)
        try:
            p = subprocess.run([sys.executable, script], cwd=ROOT, capture_output=True, text=True, timeout=args.timeout)
            rec["printed_output"] = p.stdout[-6000:]
            rec["status"] = f"has no --json option yet (printed output kept, exit {p.returncode})"
            sys.stdout.write(p.stdout[-6000:])
        except subprocess.TimeoutExpired:
            rec["status"] = "has no --json option yet; without it, timed out"
    else:
        rec["status"] = f"failed (exit {rc})"
        rec["stderr_tail"] = se[-3000:]
        print(se[-3000:], file=sys.stderr)
    print(f"   -> {rec['status']} in {rec['wall_s']} s", flush=True)
    return rec


def compare(results):
    """Figures that need two benchmarks of the same run: MAGP against the peer."""
    m = results.get("model", {}).get("result")
    p = results.get("peer", {}).get("result")
    if not m or not p or "fp32" not in p["details"]["runs"]:
        return []
    c2 = next((c for c in m["details"]["configs"] if (c["spec"]["views"], c["spec"]["bf16"], c["spec"]["setting"]) == (2, False, "full")
               and c["spec"]["in"] == 280), None)
    if c2 is None:
        return []
    da3 = p["details"]["runs"]["fp32"]["forward_ms"]["median"]
    ours_fwd = c2["forward_ms"]["median"]
    ours = c2["call_ms"]["median"]
    # like for like: network forward against network forward; the Reconstructor call also
    # resizes, completes the depth and back-projects every pixel, which DA3's forward does not
    F = [bu.figure("target: 2 views default >= 10x faster than DA3-Small (fp32 forward both, same 2x280x280 input)",
                   round(da3 / ours_fwd, 1), "x", ">= 10", da3 / ours_fwd >= 10,
                   note=f"DA3-Small forward {da3:.0f} ms vs MAGP forward {ours_fwd:.1f} ms"),
         bu.figure("DA3-Small forward / MAGP whole Reconstructor call (fp32)", round(da3 / ours, 1), "x",
                   note=f"{da3:.0f} ms vs {ours:.1f} ms (resize, depth completion and points included)")]
    if "bf16" in p["details"]["runs"]:
        b2 = next((c for c in m["details"]["configs"] if (c["spec"]["views"], c["spec"]["bf16"], c["spec"]["setting"]) == (2, True, "full")
                   and c["spec"]["in"] == 280), None)
        if b2:
            d16 = p["details"]["runs"]["bf16"]["forward_ms"]["median"]
            F.append(bu.figure("2 views default, both in bf16 autocast: DA3-Small forward / MAGP forward (call)",
                               f"{d16 / b2['forward_ms']['median']:.1f} ({d16 / b2['call_ms']['median']:.1f})", "x",
                               note=f"{d16:.0f} ms vs {b2['forward_ms']['median']:.1f} ({b2['call_ms']['median']:.1f}) ms"))
    return F


def fmt(v):
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"
    return str(v)


def markdown(report):
    m = report["machine"]
    lines = []
    load = report["load_label"]
    lines.append(f"Measured by `make bench` on {m['date_utc']}: {m['cpu']}, {m['logical_cpus']} logical CPUs "
                 f"({', '.join(m['cpu_flags']) or 'no AVX-512/AMX flags'}), {m['memory_gb']} GB, torch {report.get('torch', '?')}, "
                 f"{report['threads']} threads.")
    lines.append("")
    if load != "quiet":
        lines.append(f"**These figures were taken {load}: they are not this machine's quiet figures.**")
    else:
        lines.append("Machine quiet during the run (no other process using more than a quarter of a core).")
    if report.get("quick"):
        lines.append("")
        lines.append("**Smoke-test run (`--quick`, tiny iteration counts): not for quoting.**")
    lines.append("")
    targets = [(r, f) for r, fs in report["figures_by_bench"].items() for f in fs if f.get("target")]
    if targets:
        lines += ["| target | measured | result |", "|---|---|---|"]
        for r, f in targets:
            res = "—" if f["pass"] is None else ("PASS" if f["pass"] else "**FAIL**")
            name = f["name"].removeprefix("target: ")
            tgt = str(f["target"]) + ("" if not f["unit"] or f["unit"] in str(f["target"]) else " " + f["unit"])
            lines.append(f"| {name} ({tgt}) | {fmt(f['value'])} {f['unit']} | {res} |")
        lines.append("")
    for name, _ in SUITE:
        r = report["benchmarks"].get(name)
        if r is None:
            continue
        if r["status"] != "ok" and "result" not in r:
            continue
        res = r["result"]
        figs = [f for f in report["figures_by_bench"].get(name, []) if not f.get("target")]
        if not figs:
            continue
        lab = res.get("load_label") or f"load just before it: {bu.load_label(r['load_before'])}"
        lines.append(f"**{name}** (`{r['script']}`, {lab})")
        lines.append("")
        lines += ["| figure | value | note |", "|---|---|---|"]
        for f in figs:
            note = (f.get("note") or "").replace("|", "/")
            lines.append(f"| {f['name']} | {fmt(f['value'])} {f.get('unit') or ''} | {note} |")
        lines.append("")
    for name, r in report["benchmarks"].items():
        if r.get("printed_output"):
            lines.append(f"**{name}** (`{r['script']}` has no `--json` option yet; what it printed)")
            lines += ["", "```", r["printed_output"].rstrip(), "```", ""]
    other = [(n, r) for n, r in report["benchmarks"].items() if r["status"] != "ok"]
    if other:
        lines.append("Not measured in this run: " + "; ".join(f"`{r['script']}` {r['status']}" for n, r in other) + ".")
        lines.append("")
    if report.get("png"):
        lines.append(f"![MAGP forward time against views and resolution, by stage]({report['png']})")
        lines.append("")
    return "\n".join(lines)


def flatten_figures(res):
    """A benchmark's figures; a JSON without a `figures` list is shown leaf by leaf (numbers
    and short strings only), so other formats still appear instead of being dropped."""
    if isinstance(res.get("figures"), list):
        return [dict(bu.figure(f.get("name", "?"), f.get("value")), **f) for f in res["figures"] if isinstance(f, dict)]
    out = []
    for key, rows in res.items():
        # a list of row dicts (e.g. {"op": ..., "median_ms": ..., "target": ..., "ok": ...})
        if isinstance(rows, list) and rows and all(isinstance(r, dict) for r in rows):
            for r in rows:
                out.append(_row_figure(r))
    if out:
        return out

    def walk(x, path):
        if len(out) >= 40:
            return
        if isinstance(x, dict):
            for k, v in x.items():
                walk(v, f"{path}.{k}" if path else str(k))
        elif isinstance(x, (int, float)) and not isinstance(x, bool):
            out.append(bu.figure(path, x))
        elif isinstance(x, str) and len(x) < 80 and path not in ("name",):
            out.append(bu.figure(path, x))
    walk({k: v for k, v in res.items() if k not in ("machine", "load")}, "")
    return out


def _row_figure(r):
    name = next((str(r[k]) for k in ("name", "op", "figure", "stage", "operation") if k in r), "?")
    if "family" in r:
        name = f"{name} ({r['family']})"
    vkey = next((k for k in ("value", "median_ms", "median", "p50_ms") if k in r), None)
    if vkey is None:
        vkey = next((k for k, v in r.items() if isinstance(v, (int, float)) and not isinstance(v, bool)), None)
    value = r.get(vkey) if vkey else None
    unit = "ms" if vkey and vkey.endswith("_ms") else r.get("unit", "")
    passed = r.get("pass", r.get("ok"))
    notes = [f"{k} {fmt(v)}" for k, v in r.items()
             if k not in (vkey, "name", "op", "figure", "stage", "operation", "family", "target", "ok", "pass", "unit")
             and isinstance(v, (int, float)) and not isinstance(v, bool)]
    return bu.figure(name, round(value, 4) if isinstance(value, float) else value, unit,
                     r.get("target"), passed if isinstance(passed, bool) else None, ", ".join(notes))


def update_readme(path, md):
    begin, end = "<!-- bench:begin -->", "<!-- bench:end -->"
    if not os.path.isfile(path):
        return False
    with open(path) as f:
        text = f.read()
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        return False
    new = text[:i + len(begin)] + "\n" + md.rstrip() + "\n" + text[j:]
    if new != text:
        with open(path, "w") as f:
            f.write(new)
    return True


def write_report(args, results, load0, load1, torch_version, final):
    figs = {n: flatten_figures(r["result"]) for n, r in results.items() if "result" in r}
    cmp_ = compare(results)
    if cmp_:
        figs["model vs peer"] = cmp_
    labels = [bu.load_label(load0)] + ([bu.load_label(load1)] if load1 else [])
    labels += [r["result"].get("load_label") or bu.load_label(r["load_before"]) for r in results.values() if "result" in r]
    under = [lab for lab in labels if lab.startswith("UNDER LOAD")]
    report = {
        "machine": bu.machine_info(),
        "torch": torch_version,
        "threads": args.threads or os.cpu_count(),
        "quick": args.quick,
        "complete": final,
        "load_label": under[0] if under else ("quiet" if all(lab == "quiet" for lab in labels) else "unknown"),
        "load_start": load0, "load_end": load1,
        "benchmarks": results,
        "figures_by_bench": figs,
    }
    png = os.path.join(args.out, "cost_curve.png")
    if "model" in results and "result" in results["model"] and os.path.isfile(png):
        report["png"] = os.path.relpath(png, ROOT)
    md = markdown(report)
    if not final:
        md = "**Partial: the run is still going or was interrupted.**\n\n" + md
    bu.write_json(os.path.join(args.out, "bench.json"), report)
    with open(os.path.join(args.out, "bench.md"), "w") as f:
        f.write(md + "\n")
    return md


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny iteration counts (smoke test; not for quoting)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads for the model benchmarks (default: all cores)")
    ap.add_argument("--out", default=os.path.join(BENCH, "results"), help="results folder (default bench/results)")
    ap.add_argument("--readme", default=os.path.join(ROOT, "README.md"),
                    help="README whose bench:begin/end block gets the table ('' = leave it)")
    ap.add_argument("--only", default="", help="comma-separated subset of: " + ",".join(n for n, _ in SUITE))
    ap.add_argument("--timeout", type=int, default=1800, help="seconds per benchmark script")
    args = ap.parse_args(argv)
    args.out = os.path.abspath(args.out)
    os.makedirs(args.out, exist_ok=True)
    only = {s for s in args.only.split(",") if s}
    unknown = only - {n for n, _ in SUITE}
    if unknown:
        ap.error(f"--only: unknown benchmark(s) {sorted(unknown)}")

    import torch

    load0 = bu.other_load(2.0)
    print(f"run_all: {bu.cpu_model()}, {os.cpu_count()} CPUs; {bu.load_label(load0)}", flush=True)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, _ in SUITE:
            if only and name not in only:
                continue
            results[name] = run_one(name, args, tmp)
            # results so far, so an interrupted run still leaves what it measured
            write_report(args, results, load0, None, torch.__version__, final=False)
    load1 = bu.other_load(2.0)
    md = write_report(args, results, load0, load1, torch.__version__, final=True)
    if args.readme and update_readme(args.readme, md):
        print(f"updated the bench block of {os.path.relpath(args.readme, ROOT)}")
    print()
    print(md)
    print(f"wrote {os.path.relpath(args.out, ROOT)}/bench.json and bench.md")
    bad = [n for n, r in results.items() if r["status"].startswith("failed")]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
