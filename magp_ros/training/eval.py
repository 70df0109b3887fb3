"""magp_eval: measure MAGP the way the paper does, on a held-out synthetic split.

    magp_eval                                   # 200 scenes, 2 views, 320x240, shipped weights
    magp_eval --n 20 --threads 1 --out out/eval/quick.md     # JSON next to it (quick.json)
    magp_eval --weights out/magp/other.safetensors --json /tmp/e.json
    magp_eval --probe [probe args]              # token probe: magp_ros.training.probe (see _probe_main)

Held-out split. Every seed comes from `magp_ros.training.seeds`, one disjoint range per split:
the test scenes are seeds HELDOUT_SEED_BASE + i, the median-depth baseline's "training-like"
scenes MEDIAN_SEED_BASE + i, and training never draws from either, so no evaluated scene was
trained on and the baseline never sees the test scenes. Kinds cycle tabletop, bin, shelf,
room; the rig (head+wrist, stereo, ring, wrist) is drawn by the scene seed as in training.

Input settings (the paper's four): image; image+camera (K and cam_to_world of every view);
image+depth; image+camera+depth. Depth input variants from `simulate_depth_sensor`: 'realistic'
(holes at edges, dark and grazing surfaces, range limits, z^2 noise), 'sparse' (exact depth at
1-5 % random pixels) and 'dense' (0.1 % noise). Every setting sees the same images and the
same sensor depth of a scene.

Metrics (per scene, pooling the pixels of all its views, then the mean over scenes):
- depth: Abs = mean |d - d*| (m), AbsRel = mean |d - d*| / d*, delta<t = fraction of pixels
  with max(d/d*, d*/d) < t, for t = 1.03 and 1.25.
- points: e = |P - P*| the 3D error of each pixel's world point (m). Abs = mean e, AbsRel =
  mean e / r* with r* = |P* - C*| the gt distance of the point from its view's camera centre,
  delta<t = fraction with e / r* < t - 1 (so delta<1.25 means within 25 % of the distance).
  World frame: the given extrinsics' frame when cameras are given, else camera 0, as the
  Reconstructor defines it; gt points are expressed in the same frame (gt camera 0 frame).
- scale error (image+camera): |median(d / d*) - 1| per scene; the per-pixel median
  |d / d* - 1| is reported next to it.
- image only: metric figures as they come (the network's unit is mu = 10 m), and after
  per-image median alignment (d * median(d*) / median(d), per view).
- cameras predicted for views without camera input: rotation error of the relative rotation
  view 0 -> view j against gt (deg), translation error (m) and direction error (deg), focal
  error |f/f* - 1|.
- cross-view consistency: pixels of view 0 that are visible in view j per gt (gt point
  projects inside view j and agrees with view j's gt depth within 1 %) are paired with the
  nearest pixel of view j; the median distance |P_0 - P_j| of the predicted points, in metres.
  The same figure for the gt points (the nearest-pixel rounding floor) is reported next to it.
  Image only: also after the one factor per scene of the aligned points (images carry no
  scale, so the unaligned distance is in the network's guess of the unit).

Baselines, same inputs, same run: nearest-neighbour fill of the given depth (OpenCV distance
transform labels); a constant depth = median gt depth of training-like scenes (image only);
OpenCV StereoSGBM where the two views form a rectified stereo pair (same K, rotations within
0.05 deg, offset along camera x), depth = f * b / disparity, invalid disparities NN-filled.

MSEA ablation (on the first --msea-n scenes): the scene's world (given translations and
ground truth) or the given depth (and ground truth) scaled by alpha in {0.9, 1, 1.1, 2}; with
exact metric equivariance the relative metrics are identical and Abs scales by alpha. The
deviation of the output from alpha times the alpha = 1 output is printed as well.

Rigs of 3 views with partly given inputs (on --rig-n scenes of 3 views, held-out indices
RIG_INDEX_BASE + i): what robots run, and what the four settings above (every view alike) never
exercise: a depth head camera with two RGB cameras, all posed; two posed RGB cameras and one
added without calibration; a posed depth head camera with two unposed RGB cameras. Depth is
scored on the views given no depth (the ones whose depth the rig has to supply), poses on the
views given no camera.

--rgb-noise SIGMA renders the same held-out scenes with Gaussian sensor noise (std in grey
levels per channel): the renderer's images are clean, a real camera's are not.

Output: markdown tables on stdout and in --out, the same figures (and per-scene records) as
JSON in --json. The targets are checked and marked PASS / FAIL next to the figure.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

from magp_ros.training import seeds
from magp_ros.training.baselines import nn_fill, rectified_pair, sgbm_depth, stereo_baseline  # noqa: F401  (the evaluation's API)
from magp_ros.training.eval_report import markdown  # noqa: F401
from magp_ros.engine.geometry import backproject  # noqa: F401  (part of the evaluation's API)
from magp_ros.engine.metrics import (confident_half, covisible, cross_view_consistency, depth_metrics,  # noqa: F401
                                     median_align, point_metrics, relative_pose_errors, rotation_angle_deg,
                                     scale_error)

HELDOUT_SEED_BASE = seeds.TEST.start           # held-out scene i: seed HELDOUT_SEED_BASE + i
MEDIAN_SEED_BASE = seeds.MEDIAN_BASELINE.start  # training-like scenes for the median-depth baseline
KINDS = ("tabletop", "bin", "shelf", "room")
DEPTH_MODES = ("realistic", "sparse", "dense")
MSEA_ALPHAS = (0.9, 1.0, 1.1, 2.0)
RIG_INDEX_BASE = seeds.RIG_TEST.start - seeds.TEST.start   # 3-view rig scenes: held-out indices RIG_INDEX_BASE + i


def median_training_depth(n_samples=64, width=128, height=96, views=2):
    """Median gt depth over training-like scenes (training's size and kind mix) drawn from
    seeds MEDIAN_SEED_BASE + i: the image-only constant-depth baseline."""
    from magp_ros.training.synth import sample_views

    vals = [sample_views(MEDIAN_SEED_BASE + i, views, width, height)["depth"].ravel() for i in range(n_samples)]
    return float(np.median(np.concatenate(vals)))


# --------------------------------------------------------------------------- one scene

def heldout_scene(i, views=2, width=320, height=240, rgb_noise=0.0, split="test"):
    """Scene i of the test split (or of the validation split, for choosing tuned values)."""
    from magp_ros.training.synth import sample_views

    base = HELDOUT_SEED_BASE if split == "test" else seeds.VALIDATION.start
    return sample_views(base + i, views, width, height, KINDS[i % len(KINDS)], rgb_noise=rgb_noise)


def sensor_depths(sample, seed):
    """Per depth mode, the (V,H,W) sensor depth (NaN invalid) of a scene; deterministic."""
    from magp_ros.training.synth import simulate_depth_sensor

    out = {}
    for m, mode in enumerate(DEPTH_MODES):
        rng = np.random.default_rng([seed, 7, m])
        out[mode] = np.stack([
            simulate_depth_sensor(sample["depth"][v], sample["rgb"][v], rng, mode,
                                  normal=sample["normal"][v], K=sample["K"][v])
            for v in range(sample["rgb"].shape[0])])
    return out


def settings():
    """(name, camera given, depth mode or None) of every evaluated input setting."""
    s = [("image", False, None), ("image+camera", True, None)]
    s += [(f"image+depth ({m})", False, m) for m in DEPTH_MODES]
    s += [(f"image+camera+depth ({m})", True, m) for m in DEPTH_MODES]
    return s


def _frame_gt(sample, camera_given, alpha=1.0):
    """gt depth, world points, camera centres and poses in the frame the output lives in."""
    T = sample["cam_to_world"].copy()
    T[:, :3, 3] *= alpha
    if not camera_given:                      # world = camera 0
        T = np.linalg.inv(T[0])[None] @ T
    depth = sample["depth"].astype(np.float64) * alpha
    pts = np.stack([backproject(depth[v], sample["K"][v], T[v], np.float64) for v in range(len(T))])
    return depth, pts, T[:, None, None, :3, 3], T


def _run(rec, sample, camera, depth_in, alpha_t=1.0):
    V = sample["rgb"].shape[0]
    K = list(sample["K"]) if camera else None
    T = None
    if camera:
        T = sample["cam_to_world"].copy()
        T[:, :3, 3] *= alpha_t
        T = list(T)
    return rec(list(sample["rgb"]), K=K, cam_to_world=T, depth=None if depth_in is None else list(depth_in)), V


def scene_record(out, sample, camera, depth_in, pairs, alpha=1.0):
    """All metrics of one Reconstructor output against the scene's gt (scaled by alpha)."""
    gt_d, gt_p, centres, T_gt = _frame_gt(sample, camera, alpha)
    r = {"depth": depth_metrics(out["depth"], gt_d), "points": point_metrics(out["points"], gt_p, centres)}
    r["scale_err"], r["pix_rel_med"] = scale_error(out["depth"], gt_d)
    # what a user keeps by thresholding the published confidence at the scene's median
    r["depth_confident"] = depth_metrics(out["depth"], gt_d, confident_half(out["confidence"]))
    r["consistency_m"] = cross_view_consistency(out["points"], pairs)
    if depth_in is not None:
        holes = ~np.isfinite(depth_in)
        r["depth_unobserved"] = depth_metrics(out["depth"], gt_d, holes)
        r["observed_frac"] = float(1 - holes.mean())
        given = np.isfinite(depth_in)
        r["given_d1.03"] = depth_metrics(out["depth"], depth_in * alpha, given)["d1.03"]
        # pairs where at least one end had no input depth: what the network itself contributes
        hp = []
        for i, j, src, dst in pairs:
            h = holes[i].reshape(-1)[src] | holes[j].reshape(-1)[dst]
            hp.append((i, j, src[h], dst[h]))
        r["consistency_holes_m"] = cross_view_consistency(out["points"], hp)
    V = out["depth"].shape[0]
    if not camera and V > 1:
        errs = [relative_pose_errors(out["cam_to_world"], T_gt, 0, j) for j in range(1, V)]
        r["rot_err_deg"] = float(np.mean([e[0] for e in errs]))
        r["trans_err_m"] = float(np.mean([e[1] for e in errs]))
        r["trans_dir_err_deg"] = float(np.nanmean([e[2] for e in errs])) if any(np.isfinite(e[2]) for e in errs) else math.nan
        r["focal_err"] = float(np.mean(np.abs(out["K"][:, 0, 0] / sample["K"][:, 0, 0] - 1)))
        # what predicting "no rotation" would score: the gt relative rotation itself
        r["rot_identity_deg"] = float(np.mean([relative_pose_errors(np.tile(np.eye(4), (V, 1, 1)), T_gt, 0, j)[0]
                                               for j in range(1, V)]))
    return r


def evaluate_scene(rec, i, sample, med_depth, msea=True):
    """Every setting, baseline and ablation on held-out scene i -> dict of records."""
    seed = HELDOUT_SEED_BASE + i
    V = sample["rgb"].shape[0]
    sens = sensor_depths(sample, seed)
    gt = sample["depth"].astype(np.float64)
    pairs = [(a, b) + covisible(sample["depth"], sample["K"], sample["cam_to_world"], a, b)
             for a in range(V) for b in range(V) if a != b]
    gt_pts_world = np.stack([backproject(gt[v], sample["K"][v], sample["cam_to_world"][v], np.float64) for v in range(V)])
    rec_out = {"seed": seed, "kind": sample["kind"], "rig": sample["rig"], "settings": {}, "baselines": {},
               "consistency_floor_m": cross_view_consistency(gt_pts_world, pairs),
               "covisible_px": int(sum(len(p[2]) for p in pairs))}
    base_out = {}
    for name, camera, mode in settings():
        d_in = sens[mode] if mode else None
        out, _ = _run(rec, sample, camera, d_in)
        base_out[name] = out
        r = scene_record(out, sample, camera, d_in, pairs)
        if name == "image":
            k = [median_align(out["depth"][v], gt[v]) for v in range(V)]
            aligned = out["depth"] * np.array(k)[:, None, None]
            r["depth_aligned"] = depth_metrics(aligned, gt)
            r["depth_aligned_confident"] = depth_metrics(aligned, gt, confident_half(out["confidence"]))
            ks = median_align(out["depth"], gt)
            _, gt_p, centres, _ = _frame_gt(sample, False)
            r["points_aligned"] = point_metrics(out["points"] * ks, gt_p, centres)
            # images carry no scale: the distance in the gt's metres, after the same one factor
            c = r["consistency_m"]
            r["points_aligned_factor"] = ks
            r["consistency_aligned_m"] = None if c is None or not np.isfinite(c) else ks * c
        rec_out["settings"][name] = r

    # baselines
    b = rec_out["baselines"]
    const = np.full_like(gt, med_depth)
    b["median training depth"] = {"depth": depth_metrics(const, gt)}
    b["median depth, aligned"] = {"depth": depth_metrics(np.broadcast_to(np.median(gt.reshape(V, -1), 1)[:, None, None], gt.shape), gt)}
    for mode in DEPTH_MODES:
        filled = np.stack([nn_fill(d) for d in sens[mode]])
        holes = ~np.isfinite(sens[mode])
        b[f"NN fill ({mode})"] = {"depth": depth_metrics(filled, gt), "depth_unobserved": depth_metrics(filled, gt, holes),
                                  "observed_frac": float(1 - holes.mean())}
    if V == 2:
        sg = stereo_baseline(sample["rgb"], sample["K"], sample["cam_to_world"])
        if sg is not None:
            valid = np.isfinite(sg)
            b["SGBM"] = {"depth": depth_metrics(nn_fill(sg), gt[0]), "depth_valid": depth_metrics(sg, gt[0], valid),
                         "valid_frac": float(valid.mean()),
                         "magp": depth_metrics(base_out["image+camera"]["depth"][0], gt[0]),
                         "magp_valid": depth_metrics(base_out["image+camera"]["depth"][0], gt[0], valid)}

    # MSEA ablation: t (image+camera) or D (image+depth realistic) and gt scaled by alpha
    if msea:
        ab = {"t": {}, "D": {}}
        for a in MSEA_ALPHAS:
            if a == 1.0:
                o_t, o_d = base_out["image+camera"], base_out["image+depth (realistic)"]
            else:
                o_t, _ = _run(rec, sample, True, None, alpha_t=a)
                o_d, _ = _run(rec, sample, False, sens["realistic"] * a)
            for key, o, camera, d_in, ref in (("t", o_t, True, None, base_out["image+camera"]),
                                              ("D", o_d, False, sens["realistic"] * a, base_out["image+depth (realistic)"])):
                rr = scene_record(o, sample, camera, d_in, pairs, alpha=a)
                dev = np.abs(o["depth"].astype(np.float64) / (a * ref["depth"].astype(np.float64)) - 1)
                rr["equiv_dev_max"] = float(dev.max())
                rr["equiv_dev_med"] = float(np.median(dev))
                ab[key][str(a)] = rr
        rec_out["msea"] = ab
    return rec_out


def rig_settings():
    """(name, camera given per view, depth given per view) of the 3-view partly given rigs."""
    return [("RGB-D head + 2 posed RGB", (True, True, True), (True, False, False)),
            ("2 posed RGB + 1 unposed RGB", (True, True, False), (False, False, False)),
            ("RGB-D head + 2 unposed RGB", (True, False, False), (True, False, False))]


def rig_scene_record(out, sample, cams, deps):
    """Metrics of one partly given rig: depth on the views given no depth, depth and pose error
    of the views given no camera. View 0 is always posed, so the output's world frame is the
    given (gt) one."""
    gt = sample["depth"].astype(np.float64)
    V = gt.shape[0]
    no_depth = [v for v in range(V) if not deps[v]]
    unposed = [v for v in range(V) if not cams[v]]
    r = {"depth_no_input": depth_metrics(out["depth"][no_depth], gt[no_depth])}
    if unposed:
        r["depth_unposed"] = depth_metrics(out["depth"][unposed], gt[unposed])
        r["rot_err_deg"] = [relative_pose_errors(out["cam_to_world"], sample["cam_to_world"], 0, j)[0] for j in unposed]
    return r


def evaluate_rig_scene(rec, i, sample):
    """Every partly given rig setting on 3-view held-out scene RIG_INDEX_BASE + i -> record.
    The depth camera is a 'realistic' sensor (holes, range, noise), as in `sensor_depths`."""
    seed = HELDOUT_SEED_BASE + RIG_INDEX_BASE + i
    sensor = sensor_depths(sample, seed)["realistic"]
    V = sample["rgb"].shape[0]
    r = {"seed": seed, "kind": sample["kind"], "rig": sample["rig"], "settings": {}}
    for name, cams, deps in rig_settings():
        out = rec(list(sample["rgb"]),
                  K=[sample["K"][v] if cams[v] else None for v in range(V)],
                  cam_to_world=[sample["cam_to_world"][v] if cams[v] else None for v in range(V)],
                  depth=[sensor[v] if deps[v] else None for v in range(V)])
        r["settings"][name] = rig_scene_record(out, sample, cams, deps)
    return r


def summarise_rigs(records):
    """Rig scene records -> {setting: summary} (means over scenes; rotation over unposed views)."""
    S = {}
    for name, _, _ in rig_settings():
        rs = [r["settings"][name] for r in records]
        s = {"scenes": len(rs), "depth_no_input": _avg_metrics([r["depth_no_input"] for r in rs])}
        if "rot_err_deg" in rs[0]:
            rots = [e for r in rs for e in r["rot_err_deg"]]
            s["depth_unposed"] = _avg_metrics([r["depth_unposed"] for r in rs])
            s["rot_err_deg_median"] = _median(rots)
            s["rot_err_frac_le5"] = _mean([float(e <= 5) for e in rots])
        S[name] = s
    return S


# --------------------------------------------------------------------------- summary

def _mean(xs):
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    return float(np.mean(xs)) if xs else math.nan


def _median(xs):
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    return float(np.median(xs)) if xs else math.nan


def _avg_metrics(dicts):
    dicts = [d for d in dicts if d is not None and d.get("n", 0) > 0]
    keys = ("abs", "absrel", "d1.03", "d1.25")
    out = {k: _mean([d[k] for d in dicts]) for k in keys}
    out["scenes"] = len(dicts)
    return out


def summarise(records):
    """Scene records -> summary dict (means over scenes; medians where named)."""
    S = {"settings": {}, "baselines": {}, "msea": {"t": {}, "D": {}}, "per_kind": {}}
    names = [n for n, _, _ in settings()]
    for name in names:
        rs = [r["settings"][name] for r in records]
        s = {"depth": _avg_metrics([r["depth"] for r in rs]), "points": _avg_metrics([r["points"] for r in rs]),
             "depth_confident": _avg_metrics([r.get("depth_confident") for r in rs]),
             "scale_err_median": _median([r["scale_err"] for r in rs]),
             "pix_rel_median": _median([r["pix_rel_med"] for r in rs]),
             "consistency_m_median": _median([r["consistency_m"] for r in rs]),
             "consistency_holes_m_median": _median([r.get("consistency_holes_m") for r in rs])}
        if "depth_unobserved" in rs[0]:
            s["depth_unobserved"] = _avg_metrics([r["depth_unobserved"] for r in rs])
            s["observed_frac"] = _mean([r["observed_frac"] for r in rs])
            s["given_d1.03_min"] = float(np.nanmin([r["given_d1.03"] for r in rs]))
        if "rot_err_deg" in rs[0]:
            for k in ("rot_err_deg", "trans_err_m", "trans_dir_err_deg", "focal_err"):
                s[k + "_median"] = _median([r[k] for r in rs])
                s[k + "_mean"] = _mean([r[k] for r in rs])
            s["rot_err_frac_le5"] = _mean([float(r["rot_err_deg"] <= 5) for r in rs])
            s["rot_identity_deg_median"] = _median([r["rot_identity_deg"] for r in rs])
            s["rot_err_deg_median_non_stereo"] = _median([r["settings"][name]["rot_err_deg"] for r in records
                                                          if not r["rig"].startswith("stereo")])
        if "depth_aligned" in rs[0]:
            s["depth_aligned"] = _avg_metrics([r["depth_aligned"] for r in rs])
            s["depth_aligned_confident"] = _avg_metrics([r.get("depth_aligned_confident") for r in rs])
            s["points_aligned"] = _avg_metrics([r["points_aligned"] for r in rs])
            s["consistency_aligned_m_median"] = _median([r.get("consistency_aligned_m") for r in rs])
        S["settings"][name] = s
    S["consistency_floor_m_median"] = _median([r["consistency_floor_m"] for r in records])
    bnames = sorted({k for r in records for k in r["baselines"]})
    for bn in bnames:
        rs = [r["baselines"][bn] for r in records if bn in r["baselines"]]
        s = {"scenes": len(rs)}
        for k in rs[0]:
            if isinstance(rs[0][k], dict):
                s[k] = _avg_metrics([r[k] for r in rs])
            else:
                s[k] = _mean([r[k] for r in rs])
        S["baselines"][bn] = s
    ms = [r for r in records if "msea" in r]
    S["msea"]["scenes"] = len(ms)
    if ms:
        for key in ("t", "D"):
            for a in MSEA_ALPHAS:
                rs = [r["msea"][key][str(a)] for r in ms]
                S["msea"][key][str(a)] = {"depth": _avg_metrics([r["depth"] for r in rs]),
                                          "points": _avg_metrics([r["points"] for r in rs]),
                                          "equiv_dev_max": float(np.max([r["equiv_dev_max"] for r in rs])),
                                          "equiv_dev_median": _median([r["equiv_dev_med"] for r in rs])}
    for kind in KINDS:
        rk = [r for r in records if r["kind"] == kind]
        if rk:
            S["per_kind"][kind] = {"scenes": len(rk), **{n: _avg_metrics([r["settings"][n]["depth"] for r in rk])["d1.25"]
                                                          for n in names}}
    S["targets"] = targets(S)
    return S


def targets(S):
    """The targets -> list of dict(name, value, threshold, pass)."""
    st, bl = S["settings"], S["baselines"]
    T = []

    def add(name, value, op, thr, note=""):
        ok = bool(np.isfinite(value) and np.isfinite(thr) and (value <= thr if op == "<=" else value >= thr))
        T.append({"target": name, "value": value, "op": op, "threshold": thr, "pass": ok, "note": note})

    sp, nn_sp = st["image+depth (sparse)"], bl["NN fill (sparse)"]
    add("image+depth sparse 1-5%: Abs on unobserved pixels <= 0.8 x NN fill", sp["depth_unobserved"]["abs"], "<=",
        0.8 * nn_sp["depth_unobserved"]["abs"], f"NN fill {nn_sp['depth_unobserved']['abs']:.4f} m")
    add("image+depth sparse 1-5%: Abs on all pixels <= 0.8 x NN fill", sp["depth"]["abs"], "<=",
        0.8 * nn_sp["depth"]["abs"], f"NN fill {nn_sp['depth']['abs']:.4f} m")
    re, nn_re = st["image+depth (realistic)"], bl["NN fill (realistic)"]
    add("image+depth realistic holes: Abs on hole pixels <= 0.8 x NN fill", re["depth_unobserved"]["abs"], "<=",
        0.8 * nn_re["depth_unobserved"]["abs"], f"NN fill {nn_re['depth_unobserved']['abs']:.4f} m")
    ic = st["image+camera"]
    add("image+camera: median over scenes of |median(pred/gt) - 1| <= 10%", ic["scale_err_median"], "<=", 0.10)
    add("image+camera: median per-pixel |pred/gt - 1| (median over scenes) <= 10%", ic["pix_rel_median"], "<=", 0.10)
    add("image+camera: delta<1.25 >= 0.75", ic["depth"]["d1.25"], ">=", 0.75)
    im = st["image"]
    add("image only, per-image median aligned: delta<1.25 >= 0.65", im["depth_aligned"]["d1.25"], ">=", 0.65)
    add("image only, aligned: delta<1.25 above the aligned median-depth baseline", im["depth_aligned"]["d1.25"], ">=",
        bl["median depth, aligned"]["depth"]["d1.25"] + 0.05, "baseline + 0.05 ('clearly above')")
    rots = [(n, s["rot_err_deg_median"]) for n, s in st.items() if "rot_err_deg_median" in s]
    for n, v in rots:
        add(f"{n}: predicted pose rotation error (median over scenes) <= 5 deg", v, "<=", 5.0)
    return T


# --------------------------------------------------------------------------- CLI

def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def run(args):
    from magp_ros.engine.reconstructor import Reconstructor

    t0 = time.time()
    rec = Reconstructor(weights=args.weights, num_threads=args.threads)
    med = median_training_depth(args.median_samples, views=args.views)
    records = []
    for i in range(args.n):
        sample = heldout_scene(i, args.views, args.width, args.height, args.rgb_noise, args.split)
        records.append(evaluate_scene(rec, i, sample, med, msea=i < args.msea_n))
        if not args.quiet and ((i + 1) % 10 == 0 or i + 1 == args.n):
            print(f"[magp_eval] {i + 1}/{args.n} scenes, {time.time() - t0:.0f} s", file=sys.stderr, flush=True)
    rig_records = []
    for i in range(args.rig_n):
        rig_records.append(evaluate_rig_scene(rec, i, heldout_scene(RIG_INDEX_BASE + i, 3, args.width, args.height, args.rgb_noise, args.split)))
        if not args.quiet and ((i + 1) % 10 == 0 or i + 1 == args.rig_n):
            print(f"[magp_eval] rigs {i + 1}/{args.rig_n} scenes, {time.time() - t0:.0f} s", file=sys.stderr, flush=True)
    S = summarise(records)
    if rig_records:
        S["rigs"] = summarise_rigs(rig_records)
    family_records = {}
    if args.families:
        from magp_ros.training import families

        log = None if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
        family_records = families.run(rec, args.families, args.split, log)
        S["families"] = families.summarise(family_records)
    meta = {"n": args.n, "views": args.views, "width": args.width, "height": args.height, "rgb_noise": args.rgb_noise,
            "weights": args.weights or "shipped (magp_ros/weights/magp.safetensors)",
            "steps": rec.meta.get("steps", "?"), "median_depth": med, "median_samples": args.median_samples,
            "heldout_seed_base": HELDOUT_SEED_BASE, "median_seed_base": MEDIAN_SEED_BASE,
            "model_input": list(rec.model_size(args.width / args.height)), "msea_scenes": min(args.msea_n, args.n),
            "rig_scenes": args.rig_n, "rig_index_base": RIG_INDEX_BASE,
            "split": args.split, "families": args.families, "wall_s": time.time() - t0}
    return S, meta, records, rig_records, family_records


def _probe_main(argv):
    """`magp_eval --probe ARGS`: the token-probe evaluation (magp_ros.training.probe, policy engineer's),
    with ARGS passed to it unchanged."""
    try:
        from magp_ros.training.probe import main as probe_main
    except ImportError as e:
        print(f"magp_eval --probe: the token probe is not available ({e})", file=sys.stderr)
        return 2
    return probe_main(argv)


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--probe" in argv:
        argv.remove("--probe")
        return _probe_main(argv)
    ap = argparse.ArgumentParser(prog="magp_eval", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", help="safetensors weights (default: shipped)")
    ap.add_argument("--n", type=int, default=200, help="held-out scenes (default 200)")
    ap.add_argument("--views", type=int, default=2, help="views per scene (default 2)")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    ap.add_argument("--rgb-noise", type=float, default=0.0,
                    help="Gaussian sensor noise on the held-out images, std in 0..255 per channel (default 0: "
                         "the renderer's clean images; real cameras have about 1-3)")
    ap.add_argument("--median-samples", type=int, default=64, help="training-like scenes for the median-depth baseline")
    ap.add_argument("--msea-n", type=int, default=50,
                    help="run the MSEA ablation (6 extra forwards per scene) on the first this many scenes (default 50; 0: skip)")
    ap.add_argument("--rig-n", type=int, default=40,
                    help="3-view scenes for the partly given rigs (3 Reconstructor calls each; default 40; 0: skip)")
    ap.add_argument("--families", type=int, default=24,
                    help="scenes per family for the in-family / out-of-family / real table (default 24; 0: skip)")
    ap.add_argument("--split", choices=("test", "validation"), default="test",
                    help="in-family scenes: the held-out test split (default) or the validation split, "
                         "the one to choose tuned values on")
    ap.add_argument("--out", default="out/eval/magp_eval.md", help="markdown report (default out/eval/magp_eval.md)")
    ap.add_argument("--json", help="JSON report (default: --out with .json)")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error("--n must be >= 1")
    if args.rig_n < 0:
        ap.error("--rig-n must be >= 0")
    if not 1 <= args.views <= 8:
        ap.error("--views must be 1..8")
    if not 0 <= args.rgb_noise < 255:
        ap.error("--rgb-noise must be in [0, 255)")
    if args.families < 0:
        ap.error("--families must be >= 0")
    S, meta, records, rig_records, family_records = run(args)
    md = markdown(S, meta)
    if "families" in S:
        from magp_ros.training.families import markdown as families_markdown

        md += "\n\n" + families_markdown(S["families"]) + "\n"
    print(md)
    json_path = args.json or os.path.splitext(args.out)[0] + ".json"
    for p in (args.out, json_path):
        if os.path.dirname(p):
            os.makedirs(os.path.dirname(p), exist_ok=True)
    # written whole or not at all: an interrupted run leaves no report that looks complete
    for path, write in ((args.out, lambda f: f.write(md)),
                        (json_path, lambda f: json.dump(_jsonable({"meta": meta, "summary": S, "scenes": records,
                                                                   "rig_scenes": rig_records,
                                                                   "family_scenes": family_records}), f, indent=1))):
        with open(path + ".incomplete", "w") as f:
            write(f)
        os.replace(path + ".incomplete", path)
    print(f"wrote {args.out} and {json_path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
