"""magp_eval's markdown report."""
from __future__ import annotations

import numpy as np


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
    from magp_ros.training.eval import DEPTH_MODES, HELDOUT_SEED_BASE, KINDS, MSEA_ALPHAS, RIG_INDEX_BASE

    noise = f", sensor noise std {meta['rgb_noise']:g}" if meta.get("rgb_noise") else ""
    split = "held-out" if meta.get("split", "test") == "test" else "validation"
    L = [f"# magp_eval — {meta['n']} {split} scenes, {meta['views']} views, {meta['width']}x{meta['height']}{noise}",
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
    L += ["", "## Targets", "", "| target | value | threshold | result |", "|---|---|---|---|"]
    for t in S["targets"]:
        note = f" ({t['note']})" if t["note"] else ""
        L.append(f"| {t['target']}{note} | {_f(t['value'], 4)} | {t['op']} {_f(t['threshold'], 4)} | {'PASS' if t['pass'] else 'FAIL'} |")
    return "\n".join(L) + "\n"
