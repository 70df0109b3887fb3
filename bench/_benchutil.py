"""Helpers shared by the benchmark scripts (run_all, bench_model, bench_peer, bench_dds).

The JSON a benchmark script writes with `--json PATH` (what run_all collects):

    {"name": "model", "figures": [figure, ...], "details": {...anything...}, "load": {...}}
    figure = {"name": str, "value": number | str | null, "unit": str,
              "target": str | null, "pass": bool | null, "note": str}

`figures` is what the markdown table shows; `details` keeps the raw measurements.
"""
from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
import time


def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_flags():
    """The ISA features that decide which matmul kernels run (AVX-512, AMX, ...)."""
    want = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile", "amx_int8")
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    have = set(line.split(":", 1)[1].split())
                    return [w for w in want if w in have]
    except OSError:
        pass
    return []


def machine_info():
    import psutil

    return {
        "date_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "cpu": cpu_model(),
        "cpu_flags": cpu_flags(),
        "logical_cpus": os.cpu_count(),
        "memory_gb": round(psutil.virtual_memory().total / 2**30, 1),
        "python": platform.python_version(),
    }


def other_load(seconds=1.0):
    """CPU used by processes other than this one and its children over `seconds`, in cores,
    and the busiest of them. The machine is shared: figures taken while something else is
    using the cores are labelled 'under load', never passed off as quiet figures."""
    import psutil

    me = psutil.Process()
    mine = {me.pid} | {c.pid for c in me.children(recursive=True)}
    procs = []
    for p in psutil.process_iter(["pid", "name", "cmdline"]):
        if p.pid in mine:
            continue
        try:
            p.cpu_percent(None)
            procs.append(p)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    time.sleep(seconds)
    busy = []
    for p in procs:
        try:
            c = p.cpu_percent(None)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        if c > 1.0:
            cmd = " ".join(p.info.get("cmdline") or [p.info.get("name") or "?"])
            busy.append((c, p.pid, cmd[:100]))
    busy.sort(reverse=True)
    cores = sum(c for c, _, _ in busy) / 100.0
    return {
        "other_cores_busy": round(cores, 2),
        "loadavg_1m": round(os.getloadavg()[0], 2),
        "busiest": [{"cpu_percent": round(c, 1), "pid": pid, "cmd": cmd} for c, pid, cmd in busy[:3]],
    }


def load_label(load, threshold=0.25):
    """'quiet' or 'UNDER LOAD (...)' from other_load()'s result."""
    if load is None:
        return "unknown"
    if load["other_cores_busy"] < threshold:
        return "quiet"
    top = load["busiest"][0]["cmd"] if load["busiest"] else "?"
    return f"UNDER LOAD ({load['other_cores_busy']:.1f} cores busy elsewhere, e.g. {top[:60]})"


def stats_ms(samples_s):
    """Median, p95, min, mean of a list of durations in seconds -> ms."""
    import numpy as np

    a = np.asarray(samples_s, dtype=np.float64) * 1e3
    return {
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "min": float(a.min()),
        "mean": float(a.mean()),
        "n": int(a.size),
    }


def peak_rss_mb():
    """Peak resident set size of this process so far (Linux ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def figure(name, value, unit="", target=None, passed=None, note=""):
    return {"name": name, "value": value, "unit": unit, "target": target, "pass": passed, "note": note}


def run_worker(script, args, timeout):
    """Run `python script --worker ...` in a fresh process (clean peak RSS, no state carried
    between configurations) and return the JSON it prints on its last stdout line."""
    cmd = [sys.executable, script] + list(args)
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[1:])} failed (exit {p.returncode}):\n{p.stderr[-3000:]}")
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        raise RuntimeError(f"{' '.join(cmd[1:])} printed no JSON:\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
    return json.loads(lines[-1])


def write_json(path, obj):
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1, default=float)
        f.write("\n")
    os.replace(tmp, path)
