"""In-family, out-of-family and real figures side by side: the same measurements on scenes of
the training renderer (`training.synth`), of an independently written one (`training.oof`),
and on real calibrated images (`training.oof.real`, when scikit-image is installed).

Tuned values are chosen on the in-family validation split (`--split validation`); the
out-of-family and real columns are for reporting only.

Per scene (2 views, cameras given unless said):
- posed RGB (K and poses, no depth): per view the scale median(d / d*), |scale - 1|, δ<1.25,
  and whether the result flags the view's scale as unreliable (`scale_reliable`);
- images only (no K, no poses): δ<1.25 after per-view median alignment;
- depth input (K, poses and a depth pattern in every view): Abs (m) over the valid ground
  truth against nearest-neighbour fill of the same input; patterns: 1-5 % random samples,
  LiDAR-like scan lines, a depth camera's holes;
- rectified stereo pairs (posed RGB): Abs at full coverage against OpenCV SGBM +
  nearest fill, and on SGBM's valid pixels against SGBM itself.
"""
from __future__ import annotations

import math
import time

import numpy as np

from magp_ros.training import seeds

FAMILIES = ("in-family", "out-of-family", "real")
PATTERNS = ("random", "scanlines", "holes")
SIZE = (192, 256)            # (H, W) of the synthetic scenes


def _valid(d):
    return np.isfinite(d) & (d > 0)


def in_family_scenes(n, split="test", size=SIZE):
    from magp_ros.training.synth import KINDS, sample_views

    base = seeds.VALIDATION if split == "validation" else seeds.TEST
    for i in range(n):
        s = sample_views(base.seed(i), 2, size[1], size[0], KINDS[i % len(KINDS)])
        yield {"images": s["rgb"], "K": s["K"], "cam_to_world": s["cam_to_world"], "depth": s["depth"],
               "rig": s["rig"], "seed": base.seed(i), "normal": s.get("normal")}


def oof_scenes(n, size=SIZE):
    from magp_ros.training.oof import TWO_VIEW_RIGS, scenes

    yield from scenes("test", n=n, rigs=TWO_VIEW_RIGS, height=size[0], width=size[1])


def real_scenes():
    """The real calibrated pairs available here (scikit-image's Middlebury pair), or none."""
    try:
        from magp_ros.training.oof.real import middlebury_motorcycle
        yield middlebury_motorcycle()
    except ImportError:
        return


def _depth_input(family, pattern, s, rng):
    if family == "in-family":
        from magp_ros.training.synth import simulate_depth_sensor

        mode = {"random": "sparse", "scanlines": "scanlines", "holes": "realistic"}[pattern]
        return [simulate_depth_sensor(s["depth"][v], s["images"][v], rng, mode, K=s["K"][v],
                                      normal=None if s.get("normal") is None else s["normal"][v])
                for v in range(len(s["images"]))]
    from magp_ros.training.oof.depth_patterns import apply

    return [apply(pattern, s["depth"][v], s["images"][v], rng) for v in range(len(s["images"]))]


def _abs(pred, gt):
    m = _valid(gt) & np.isfinite(pred)
    return float(np.abs(pred[m] - gt[m]).mean()) if m.any() else math.nan


def _sgbm(s):
    """SGBM depth (H,W) of view 0 of a rectified pair (view 1 to its right), NaN where invalid,
    or None. A principal point offset between the views (Middlebury's doffs) is allowed."""
    from magp_ros.training.baselines import rectified_pair, sgbm_depth

    K0, K1 = s["K"][0], s["K"][1]
    same_cx = K1.copy()
    same_cx[0, 2] = K0[0, 2]                       # the pair's disparity offset is corrected below
    ok, b, right = rectified_pair(K0, same_cx, s["cam_to_world"][0], s["cam_to_world"][1])
    if not ok or not right:
        return None
    f, doffs = K0[0, 0], float(K1[0, 2] - K0[0, 2])
    d = sgbm_depth(s["images"][0], s["images"][1], f, b, min_depth=0.25)
    if doffs:
        with np.errstate(divide="ignore", invalid="ignore"):
            disp = f * b / d
            d = np.where(np.isfinite(disp), f * b / (disp + doffs), np.nan).astype(np.float32)
    return d


def _points_one_factor(out, s):
    """δ<1.25 of an images-only result's points in camera 0's frame after one scale factor for
    the whole scene (images carry no scale, but the views must agree with each other): the
    share of pixels whose point error is under 25 % of their distance from their camera."""
    from magp_ros.engine.geometry import backproject

    T0inv = np.linalg.inv(s["cam_to_world"][0])
    pairs, pred_d, gt_d = [], [], []
    for v in range(len(s["images"])):
        gt = s["depth"][v]
        m = _valid(gt) & np.isfinite(out.depth[v])
        Tv = T0inv @ s["cam_to_world"][v]                          # view v in camera 0's frame
        P = backproject(np.where(m, gt, 0.0), s["K"][v], Tv, np.float64)[m]
        pairs.append((P, out.points[v][m].astype(np.float64), Tv[:3, 3]))
        pred_d.append(out.depth[v][m])
        gt_d.append(gt[m])
    k = float(np.median(np.concatenate(gt_d)) / np.median(np.concatenate(pred_d)))
    e = np.concatenate([np.linalg.norm(k * Q - P, axis=1) for P, Q, _ in pairs])
    r = np.concatenate([np.linalg.norm(P - c, axis=1) for P, _, c in pairs])
    return float(np.mean(e / r < 0.25))


def evaluate_scene(rec, s, family, rng):
    from magp_ros.training.eval import nn_fill

    V = len(s["images"])
    images, K, T, gt = list(s["images"]), list(s["K"]), list(s["cam_to_world"]), s["depth"]
    r = {"family": family, "rig": s.get("rig"), "views": []}
    out = rec(images, K=K, cam_to_world=T)
    reliable = getattr(out, "scale_reliable", None)
    for v in range(V):
        m = _valid(gt[v]) & np.isfinite(out.depth[v])
        ratio = out.depth[v][m] / gt[v][m]
        scale = float(np.median(ratio))
        r["views"].append({"scale": scale, "d1.25": float(np.mean(np.maximum(ratio, 1 / ratio) < 1.25)),
                           "reliable": None if reliable is None else bool(reliable[v]),
                           "rig_points": int(out.rig_points.get(v, 0))})
    sg = _sgbm(s)
    if sg is not None:
        r["stereo"] = {"magp": _abs(out.depth[0], gt[0]), "sgbm_fill": _abs(nn_fill(sg), gt[0]),
                       "magp_on_sgbm": _abs(np.where(np.isfinite(sg), out.depth[0], np.nan), gt[0]),
                       "sgbm_on_sgbm": _abs(sg, gt[0]), "sgbm_coverage": float(np.isfinite(sg).mean())}
    img = rec(images)
    al = []
    for v in range(V):
        m = _valid(gt[v]) & np.isfinite(img.depth[v])
        d = img.depth[v][m] * np.median(gt[v][m]) / np.median(img.depth[v][m])
        q = d / gt[v][m]
        al.append(float(np.mean(np.maximum(q, 1 / q) < 1.25)))
    r["images_only_aligned_d1.25"] = float(np.mean(al))
    r["images_only_points_d1.25"] = _points_one_factor(img, s)
    r["depth_input"] = {}
    for p in PATTERNS:
        D = _depth_input(family, p, s, rng)
        if not any(np.isfinite(d).any() for d in D):
            continue
        o = rec(images, K=K, cam_to_world=T, depth=D)
        r["depth_input"][p] = {"magp": float(np.nanmean([_abs(o.depth[v], gt[v]) for v in range(V)])),
                               "nn_fill": float(np.nanmean([_abs(nn_fill(D[v]), gt[v]) for v in range(V)]))}
    return r


def run(rec, n=24, split="test", log=None):
    """Records of every family: {family: [scene record]}."""
    t0 = time.time()
    sources = {"in-family": in_family_scenes(n, split), "out-of-family": oof_scenes(n), "real": real_scenes()}
    out = {}
    for family, scenes in sources.items():
        out[family] = []
        for i, s in enumerate(scenes):
            out[family].append(evaluate_scene(rec, s, family, np.random.default_rng([7, i])))
            if log and (i + 1) % 8 == 0:
                log(f"[magp_eval] {family} {i + 1} scenes, {time.time() - t0:.0f} s")
    return out


def summarise(records):
    """Per family: the figures of the table."""
    S = {}
    for family, rs in records.items():
        views = [v for r in rs for v in r["views"]]
        if not views:
            S[family] = {"scenes": 0}
            continue
        err = np.array([abs(v["scale"] - 1) for v in views])
        flag = np.array([v["reliable"] is False for v in views])
        off, good = err > 0.25, err <= 0.05
        f = {"scenes": len(rs), "views": len(views),
             "scale_err_median": float(np.median(err)),
             "scale_err_mean_unflagged": float(err[~flag].mean()) if (~flag).any() else math.nan,
             "d1.25": float(np.mean([v["d1.25"] for v in views])),
             "off25": int(off.sum()), "off25_flagged": float(flag[off].mean()) if off.any() else math.nan,
             "within5": int(good.sum()), "within5_flagged": float(flag[good].mean()) if good.any() else math.nan,
             "images_only_aligned_d1.25": float(np.mean([r["images_only_aligned_d1.25"] for r in rs])),
             "images_only_points_d1.25": float(np.mean([r["images_only_points_d1.25"] for r in rs]))}
        for p in PATTERNS:
            ps = [r["depth_input"][p] for r in rs if p in r["depth_input"]]
            if ps:
                a, b = np.nanmean([x["magp"] for x in ps]), np.nanmean([x["nn_fill"] for x in ps])
                f[f"depth_{p}"] = {"magp": float(a), "nn_fill": float(b), "ratio": float(a / b), "scenes": len(ps)}
        st = [r["stereo"] for r in rs if "stereo" in r]
        if st:
            f["stereo"] = {k: float(np.nanmean([x[k] for x in st])) for k in st[0]}
            f["stereo"]["pairs"] = len(st)
        S[family] = f
    return S


def _fmt(x, nd=3, pct=False):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{100 * x:.1f}%" if pct else f"{x:.{nd}f}"


def markdown(S):
    """The side-by-side table; targets apply to the out-of-family and real columns."""
    def row(name, key, target="", **kw):
        cells = [_fmt(S[f].get(key), **kw) if S[f].get("scenes") else "n/a" for f in FAMILIES]
        return f"| {name} | " + " | ".join(cells) + f" | {target} |"

    def sub(name, key, sub_key, target="", nd=4):
        cells = []
        for f in FAMILIES:
            x = S[f].get(key)
            cells.append(_fmt(x[sub_key], nd) if x else "n/a")
        return f"| {name} | " + " | ".join(cells) + f" | {target} |"

    n = {f: S[f].get("scenes", 0) for f in FAMILIES}
    L = ["## In-family, out-of-family and real", "",
         f"Scenes: in-family {n['in-family']} (the training renderer), out-of-family {n['out-of-family']} "
         f"(an independent renderer: other layouts, materials, lighting, rigs, camera effects), real "
         f"{n['real']} (Middlebury 2014 Motorcycle, rectified, from scikit-image; n/a without it). "
         "Values are tuned on in-family validation only.", "",
         "| | in-family | out-of-family | real | target (out-of-family, real) |", "|---|---|---|---|---|",
         row("posed RGB: median \\|scale - 1\\| over views", "scale_err_median", "<= 5 %", pct=True),
         row("posed RGB: mean \\|scale - 1\\| over views not flagged", "scale_err_mean_unflagged", "<= 10 %", pct=True),
         row("posed RGB: δ<1.25", "d1.25", ">= 0.75"),
         row("posed RGB: views off by > 25 %", "off25", nd=0),
         row("posed RGB: share of those flagged unreliable", "off25_flagged", ">= 90 %", pct=True),
         row("posed RGB: views within 5 %", "within5", nd=0),
         row("posed RGB: share of those flagged unreliable", "within5_flagged", "<= 20 %", pct=True),
         row("images only, median-aligned δ<1.25", "images_only_aligned_d1.25", ">= 0.70"),
         row("images only, points with one factor per scene: δ<1.25", "images_only_points_d1.25")]
    for p, name in (("random", "1-5 % random samples"), ("scanlines", "scan lines"), ("holes", "depth camera holes")):
        L.append(sub(f"depth input, {name}: Abs (m)", f"depth_{p}", "magp"))
        L.append(sub(f"depth input, {name}: nearest fill Abs (m)", f"depth_{p}", "nn_fill"))
        L.append(sub(f"depth input, {name}: ratio", f"depth_{p}", "ratio", "<= 0.8 (real <= 0.85)", nd=3))
    L += [sub("stereo pair: Abs (m), full coverage", "stereo", "magp"),
          sub("stereo pair: SGBM + nearest fill Abs (m)", "stereo", "sgbm_fill", "above MAGP"),
          sub("stereo pair: Abs on SGBM's valid pixels", "stereo", "magp_on_sgbm"),
          sub("stereo pair: SGBM's own Abs there", "stereo", "sgbm_on_sgbm", "within 10 % of MAGP"),
          sub("stereo pair: SGBM coverage", "stereo", "sgbm_coverage", nd=3)]
    return "\n".join(L)
