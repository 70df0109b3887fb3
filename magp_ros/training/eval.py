"""magp_eval: measure MAGP the way the paper does, on a held-out synthetic split.

    magp_eval                                   # 200 scenes, 2 views, 320x240, shipped weights
    magp_eval --n 20 --threads 1 --out runs/eval/quick.md     # JSON next to it (quick.json)
    magp_eval --weights runs/magp/other.safetensors --json /tmp/e.json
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
JSON in --json. Targets of issue 3 are checked and marked PASS / FAIL next to the figure.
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
from magp_ros.engine.geometry import backproject  # noqa: F401  (part of the evaluation's API)
from magp_ros.engine.metrics import (depth_metrics, point_metrics, scale_error, confident_half, median_align, rotation_angle_deg, relative_pose_errors, covisible, cross_view_consistency)

HELDOUT_SEED_BASE = seeds.TEST.start           # held-out scene i: seed HELDOUT_SEED_BASE + i
MEDIAN_SEED_BASE = seeds.MEDIAN_BASELINE.start  # training-like scenes for the median-depth baseline
KINDS = ("tabletop", "bin", "shelf", "room")
DEPTH_MODES = ("realistic", "sparse", "dense")
MSEA_ALPHAS = (0.9, 1.0, 1.1, 2.0)
RIG_INDEX_BASE = seeds.RIG_TEST.start - seeds.TEST.start   # 3-view rig scenes: held-out indices RIG_INDEX_BASE + i


# --------------------------------------------------------------------------- baselines

def nn_fill(depth):
    """Nearest-neighbour fill of a depth map with NaN (or <= 0) holes: every pixel takes the
    value of the nearest valid pixel. All-invalid input comes back unchanged (NaN)."""
    from magp_ros.engine.rig.fill import nn_fill as fill_nearest

    d = np.asarray(depth, np.float32)
    valid = np.isfinite(d) & (d > 0)
    if valid.all() or not valid.any():
        return d.copy()
    return fill_nearest(d, valid)[0]


def rectified_pair(K0, K1, T0, T1, rot_tol_deg=0.05, off_tol=0.01, k_tol=1e-3):
    """Whether views (0, 1) form a rectified stereo pair: same K, rotations equal within
    rot_tol_deg, camera 1 offset along camera 0's x axis (y, z offsets <= off_tol * |x|).
    Returns (ok, baseline_m, right) where right is True when view 1 is on the +x side."""
    if np.abs(K0 - K1).max() > k_tol * max(K0[0, 0], 1.0):
        return False, 0.0, True
    R = T0[:3, :3].T @ T1[:3, :3]
    if rotation_angle_deg(R) > rot_tol_deg:
        return False, 0.0, True
    off = T0[:3, :3].T @ (T1[:3, 3] - T0[:3, 3])                                 # in camera 0
    b = abs(off[0])
    if b < 1e-6 or np.hypot(off[1], off[2]) > off_tol * b:
        return False, 0.0, True
    return True, float(b), bool(off[0] > 0)


def sgbm_depth(left, right, fx, baseline, min_depth=0.25, block=5):
    """OpenCV StereoSGBM depth (H,W) metres for the left view of a rectified pair (NaN where
    the disparity is invalid). The disparity range covers depths >= min_depth, capped at half
    the image width."""
    import cv2

    h, w = left.shape[:2]
    dmax = fx * baseline / min_depth
    num = int(min(max(16, math.ceil(dmax / 16) * 16), max(16, (w // 2) // 16 * 16)))
    gl = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY) if left.ndim == 3 else left
    gr = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY) if right.ndim == 3 else right
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=num, blockSize=block,
                                 P1=8 * block * block, P2=32 * block * block, disp12MaxDiff=1,
                                 uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM)
    disp = sgbm.compute(gl, gr).astype(np.float32) / 16.0
    ok = disp > 0.5
    return np.where(ok, fx * baseline / np.maximum(disp, 1e-6), np.nan).astype(np.float32)


def stereo_baseline(rgb, K, T, min_depth=0.25):
    """SGBM depth for view 0 of a 2-view set when it is a rectified pair, else None."""
    ok, b, right = rectified_pair(K[0], K[1], T[0], T[1])
    if not ok:
        return None
    if right:
        return sgbm_depth(rgb[0], rgb[1], K[0][0, 0], b, min_depth)
    # view 1 on the left: match with the images flipped so view 0 acts as the left view
    d = sgbm_depth(rgb[0][:, ::-1].copy(), rgb[1][:, ::-1].copy(), K[0][0, 0], b, min_depth)
    return d[:, ::-1].copy()


def median_training_depth(n_samples=64, width=128, height=96, views=2):
    """Median gt depth over training-like scenes (training's size and kind mix) drawn from
    seeds MEDIAN_SEED_BASE + i: the image-only constant-depth baseline."""
    from magp_ros.training.synth import sample_views

    vals = [sample_views(MEDIAN_SEED_BASE + i, views, width, height)["depth"].ravel() for i in range(n_samples)]
    return float(np.median(np.concatenate(vals)))


# --------------------------------------------------------------------------- one scene

def heldout_scene(i, views=2, width=320, height=240, rgb_noise=0.0):
    from magp_ros.training.synth import sample_views

    return sample_views(HELDOUT_SEED_BASE + i, views, width, height, KINDS[i % len(KINDS)], rgb_noise=rgb_noise)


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
    """Issue 3 targets -> list of dict(name, value, threshold, pass)."""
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


# --------------------------------------------------------------------------- markdown

def _f(x, nd=3):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "n/a"
    return f"{x:.{nd}f}"


def _row(name, m, extra=()):
    return f"| {name} | {_f(m['abs'], 4)} | {_f(m['absrel'])} | {_f(m['d1.03'])} | {_f(m['d1.25'])} |" + \
        "".join(f" {e} |" for e in extra)


HDR = "| | Abs (m) | AbsRel | δ<1.03 | δ<1.25 |"
SEP = "|---|---|---|---|---|"


def markdown(S, meta):
    noise = f", sensor noise std {meta['rgb_noise']:g}" if meta.get("rgb_noise") else ""
    L = [f"# magp_eval — {meta['n']} held-out scenes, {meta['views']} views, {meta['width']}x{meta['height']}{noise}",
         "",
         f"Weights: `{meta['weights']}` (steps: {meta.get('steps', '?')}); seeds {HELDOUT_SEED_BASE}+i "
         f"(training seeds < 2^31); kinds {', '.join(KINDS)} in turn; wall time {meta.get('wall_s', 0):.0f} s.",
         "Figures: per scene over all its views' pixels, then the mean over scenes.", ""]
    st, bl = S["settings"], S["baselines"]
    L += ["## Depth (metric, all pixels)", "", HDR, SEP]
    for n, s in st.items():
        L.append(_row(n, s["depth"]))
    L.append(_row(f"baseline: median training depth ({meta['median_depth']:.3f} m const)", bl["median training depth"]["depth"]))
    for m in DEPTH_MODES:
        L.append(_row(f"baseline: NN fill ({m})", bl[f"NN fill ({m})"]["depth"]))
    L += ["", "## Points (world frame; AbsRel and δ from |P - P*| / gt distance to the camera)", "", HDR, SEP]
    for n, s in st.items():
        L.append(_row(n, s["points"]))
    L += ["", "## Depth input: unobserved pixels (where the given depth is missing)", "",
          "| | observed | Abs (m) | AbsRel | δ<1.03 | δ<1.25 | NN fill Abs (m) | NN fill δ<1.25 |", "|---|---|---|---|---|---|---|---|"]
    for n, s in st.items():
        if "depth_unobserved" in s and s["observed_frac"] < 1:
            mode = n.split("(")[1].rstrip(")")
            nb = bl[f"NN fill ({mode})"]["depth_unobserved"]
            m = s["depth_unobserved"]
            L.append(f"| {n} | {100 * s['observed_frac']:.1f}% | {_f(m['abs'], 4)} | {_f(m['absrel'])} | {_f(m['d1.03'])} | "
                     f"{_f(m['d1.25'])} | {_f(nb['abs'], 4)} | {_f(nb['d1.25'])} |")
    given = [f"{n}: {_f(s['given_d1.03_min'])}" for n, s in st.items() if "given_d1.03_min" in s]
    L += ["", "Where depth was given, the output agrees with it (δ<1.03 vs the input; lowest scene): " + "; ".join(given) + "."]
    im = st["image"]
    L += ["", "## Image only, per-image median alignment", "", HDR, SEP,
          _row("MAGP depth, aligned", im["depth_aligned"]), _row("MAGP points, aligned (one factor per scene)", im["points_aligned"]),
          _row("baseline: median depth, aligned (= per-image gt median)", bl["median depth, aligned"]["depth"]),
          "", "## Scale (image+camera)", "",
          f"median over scenes of |median(pred/gt) - 1|: {_f(100 * st['image+camera']['scale_err_median'], 1)}%; "
          f"median per-pixel |pred/gt - 1|: {_f(100 * st['image+camera']['pix_rel_median'], 1)}%", ""]
    L += ["## Confidence: depth δ<1.25 of all pixels and of the more confident half", "",
          "(each scene's pixels at or above its median published confidence: what a threshold keeps)", "",
          "| | all pixels | confident half | AbsRel: all | AbsRel: confident half |", "|---|---|---|---|---|"]
    for n, s in st.items():
        c = s["depth_confident"]
        L.append(f"| {n} | {_f(s['depth']['d1.25'])} | {_f(c['d1.25'])} | {_f(s['depth']['absrel'])} | {_f(c['absrel'])} |")
    c = im["depth_aligned_confident"]
    L += [f"| image, median aligned | {_f(im['depth_aligned']['d1.25'])} | {_f(c['d1.25'])} | "
          f"{_f(im['depth_aligned']['absrel'])} | {_f(c['absrel'])} |", ""]
    L += ["## Cameras predicted (views without camera input; relative pose view 0 -> j vs gt)", "",
          "| | rot err median (deg) | rot err mean (deg) | ≤5° | non-stereo rigs: rot err median (deg) | identity-rotation baseline median (deg) "
          "| trans err median (m) | trans dir err median (deg) | focal err median |",
          "|---|---|---|---|---|---|---|---|---|"]
    for n, s in st.items():
        if "rot_err_deg_median" in s:
            L.append(f"| {n} | {_f(s['rot_err_deg_median'], 2)} | {_f(s['rot_err_deg_mean'], 2)} | {_f(100 * s['rot_err_frac_le5'], 0)}% | "
                     f"{_f(s['rot_err_deg_median_non_stereo'], 2)} | {_f(s['rot_identity_deg_median'], 2)} | {_f(s['trans_err_m_median'], 3)} | {_f(s['trans_dir_err_deg_median'], 1)} | {_f(100 * s['focal_err_median'], 1)}% |")
    L += ["", "## Cross-view consistency (median |P_0 - P_j| over gt-covisible pixel pairs, m)", "",
          f"gt floor from nearest-pixel pairing: {_f(S['consistency_floor_m_median'], 4)} m", "",
          "| | all pairs: median over scenes (m) | pairs with an end lacking input depth (m) |", "|---|---|---|"]
    for n, s in st.items():
        L.append(f"| {n} | {_f(s['consistency_m_median'], 4)} | {_f(s['consistency_holes_m_median'], 4)} |")
        if "consistency_aligned_m_median" in s:
            L.append(f"| {n}, points aligned (one factor per scene) | {_f(s['consistency_aligned_m_median'], 4)} | n/a |")
    sg = bl.get("SGBM")
    L += ["", "## Stereo subset (rectified pairs; view 0)", ""]
    if sg:
        L += [f"{sg['scenes']} scenes; SGBM valid on {100 * sg['valid_frac']:.1f}% of pixels (invalid NN-filled for 'all').", "",
              HDR, SEP, _row("MAGP image+camera, all pixels", sg["magp"]), _row("SGBM (NN-filled), all pixels", sg["depth"]),
              _row("MAGP image+camera, SGBM-valid pixels", sg["magp_valid"]), _row("SGBM, valid pixels", sg["depth_valid"])]
    else:
        L.append("no rectified stereo pair in this split")
    if S["msea"]["t"]:
        L += ["", f"## MSEA ablation (inputs and ground truth scaled by α; first {S['msea']['scenes']} scenes)", "",
              "| scaled | α | depth Abs (m) | Abs/α | AbsRel | δ<1.03 | δ<1.25 | points AbsRel | points δ<1.25 | max dev from α·out(1) |",
              "|---|---|---|---|---|---|---|---|---|---|"]
        for key, label in (("t", "t (image+camera)"), ("D", "D (image+depth realistic)")):
            for a in MSEA_ALPHAS:
                s = S["msea"][key][str(a)]
                d, p = s["depth"], s["points"]
                L.append(f"| {label} | {a} | {_f(d['abs'], 4)} | {_f(d['abs'] / a, 4)} | {_f(d['absrel'], 4)} | {_f(d['d1.03'], 4)} | "
                         f"{_f(d['d1.25'], 4)} | {_f(p['absrel'], 4)} | {_f(p['d1.25'], 4)} | {s['equiv_dev_max']:.1e} |")
    if S["per_kind"]:
        names = list(st)
        L += ["", "## δ<1.25 of depth per scene kind", "", "| kind | scenes | " + " | ".join(names) + " |",
              "|---|---|" + "---|" * len(names)]
        for kind, s in S["per_kind"].items():
            L.append(f"| {kind} | {s['scenes']} | " + " | ".join(_f(s[n]) for n in names) + " |")
    rigs = S.get("rigs")
    if rigs:
        n = next(iter(rigs.values()))["scenes"]
        L += ["", f"## Rigs of 3 views, partly given inputs ({n} scenes, held-out indices {RIG_INDEX_BASE}+i; depth camera 'realistic')", "",
              "| | views given no depth: Abs (m) | AbsRel | δ<1.03 | δ<1.25 | views given no camera: δ<1.25 | rot err median (deg) | ≤5° |",
              "|---|---|---|---|---|---|---|---|"]
        for name, s in rigs.items():
            m = s["depth_no_input"]
            if "rot_err_deg_median" in s:
                extra = (_f(s["depth_unposed"]["d1.25"]), _f(s["rot_err_deg_median"], 2), f"{_f(100 * s['rot_err_frac_le5'], 0)}%")
            else:
                extra = ("n/a (all posed)", "n/a", "n/a")
            L.append(_row(name, m, extra))
    L += ["", "## Targets (issue 3)", "", "| target | value | threshold | result |", "|---|---|---|---|"]
    for t in S["targets"]:
        note = f" ({t['note']})" if t["note"] else ""
        L.append(f"| {t['target']}{note} | {_f(t['value'], 4)} | {t['op']} {_f(t['threshold'], 4)} | {'PASS' if t['pass'] else 'FAIL'} |")
    return "\n".join(L) + "\n"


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
        sample = heldout_scene(i, args.views, args.width, args.height, args.rgb_noise)
        records.append(evaluate_scene(rec, i, sample, med, msea=i < args.msea_n))
        if not args.quiet and ((i + 1) % 10 == 0 or i + 1 == args.n):
            print(f"[magp_eval] {i + 1}/{args.n} scenes, {time.time() - t0:.0f} s", file=sys.stderr, flush=True)
    rig_records = []
    for i in range(args.rig_n):
        rig_records.append(evaluate_rig_scene(rec, i, heldout_scene(RIG_INDEX_BASE + i, 3, args.width, args.height, args.rgb_noise)))
        if not args.quiet and ((i + 1) % 10 == 0 or i + 1 == args.rig_n):
            print(f"[magp_eval] rigs {i + 1}/{args.rig_n} scenes, {time.time() - t0:.0f} s", file=sys.stderr, flush=True)
    S = summarise(records)
    if rig_records:
        S["rigs"] = summarise_rigs(rig_records)
    meta = {"n": args.n, "views": args.views, "width": args.width, "height": args.height, "rgb_noise": args.rgb_noise,
            "weights": args.weights or "shipped (magp_ros/weights/magp.safetensors)",
            "steps": rec.meta.get("steps", "?"), "median_depth": med, "median_samples": args.median_samples,
            "heldout_seed_base": HELDOUT_SEED_BASE, "median_seed_base": MEDIAN_SEED_BASE,
            "model_input": list(rec.model_size(args.width / args.height)), "msea_scenes": min(args.msea_n, args.n),
            "rig_scenes": args.rig_n, "rig_index_base": RIG_INDEX_BASE,
            "wall_s": time.time() - t0}
    return S, meta, records, rig_records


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
    ap.add_argument("--out", default="runs/eval/magp_eval.md", help="markdown report (default runs/eval/magp_eval.md)")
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
    S, meta, records, rig_records = run(args)
    md = markdown(S, meta)
    print(md)
    json_path = args.json or os.path.splitext(args.out)[0] + ".json"
    for p in (args.out, json_path):
        if os.path.dirname(p):
            os.makedirs(os.path.dirname(p), exist_ok=True)
    with open(args.out, "w") as f:
        f.write(md)
    with open(json_path, "w") as f:
        json.dump(_jsonable({"meta": meta, "summary": S, "scenes": records, "rig_scenes": rig_records}), f, indent=1)
    print(f"wrote {args.out} and {json_path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
