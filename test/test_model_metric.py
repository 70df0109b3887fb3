"""Metric behaviour of the shipped MAGP weights, through the Reconstructor API:
scale equivariance for every input combination that carries metric evidence, given inputs
respected, cross-view consistency in metres, and ValueErrors that name the view."""

import numpy as np
import pytest

from magp_ros.training import eval as ev
from magp_ros.engine.reconstructor import Reconstructor
from magp_ros.training.synth import sample_views, simulate_depth_sensor

W, H = 160, 120
ALPHAS = (0.5, 2.0, 5.0)
TOL = 0.005                     # 0.5 % relative deviation


@pytest.fixture(scope="module")
def rec():
    return Reconstructor(num_threads=1)           # the shipped weights


@pytest.fixture(scope="module")
def scene():
    """Three views of a held-out tabletop scene (seed outside training's range) and its sensor
    depth: realistic for views 0 and 2, sparse 3 % for view 1."""
    s = sample_views(ev.HELDOUT_SEED_BASE + 101, 3, W, H, "tabletop")
    rng = np.random.default_rng(5)
    s["sensor"] = [
        simulate_depth_sensor(s["depth"][0], s["rgb"][0], rng, "realistic", normal=s["normal"][0], K=s["K"][0]),
        simulate_depth_sensor(s["depth"][1], s["rgb"][1], rng, "sparse", density=0.03),
        simulate_depth_sensor(s["depth"][2], s["rgb"][2], rng, "realistic", normal=s["normal"][2], K=s["K"][2]),
    ]
    return s


# name: (views, K given per view, pose given per view, depth given per view); each carries
# metric evidence: >= 2 views with extrinsics, or >= 1 view with depth
COMBOS = {
    "2 views, K + pose": ([0, 1], [1, 1], [1, 1], [0, 0]),
    "2 views, pose without K": ([0, 1], [0, 0], [1, 1], [0, 0]),
    "1 view, depth": ([0], [0], [0], [1]),
    "2 views, depth on view 1 only (sparse)": ([0, 1], [0, 0], [0, 0], [0, 1]),
    "2 views, K + pose + depth": ([0, 1], [1, 1], [1, 1], [1, 1]),
    "mixed: pose on views 0, 2; depth on view 1": ([0, 1, 2], [1, 0, 1], [1, 0, 1], [0, 1, 0]),
    "mixed: pose on views 1, 2; depth on views 0, 2": ([0, 1, 2], [0, 1, 1], [0, 1, 1], [1, 0, 1]),
}


def _inputs(s, combo, alpha=1.0):
    views, kg, pg, dg = combo
    imgs = [s["rgb"][v] for v in views]
    K = [s["K"][v] if k else None for v, k in zip(views, kg)]
    T = []
    for v, p in zip(views, pg):
        if p:
            t = s["cam_to_world"][v].copy()
            t[:3, 3] *= alpha
            T.append(t)
        else:
            T.append(None)
    D = [s["sensor"][v] * alpha if d else None for v, d in zip(views, dg)]
    return imgs, K, T, D


@pytest.fixture(scope="module")
def base_outputs(rec, scene):
    return {name: rec(*_inputs(scene, c)) for name, c in COMBOS.items()}


@pytest.mark.parametrize("alpha", ALPHAS)
@pytest.mark.parametrize("name", list(COMBOS))
def test_metric_scale_equivariance(rec, scene, base_outputs, name, alpha):
    base = base_outputs[name]
    out = rec(*_inputs(scene, COMBOS[name], alpha))
    d0, d1 = base["depth"].astype(np.float64), out["depth"].astype(np.float64)
    dev = np.abs(d1 / (alpha * d0) - 1)
    assert dev.max() <= TOL, f"{name}, alpha {alpha}: depth deviates {dev.max():.2e} (median {np.median(dev):.1e})"

    t0, t1 = base["cam_to_world"][:, :3, 3], out["cam_to_world"][:, :3, 3]
    scale_t = max(np.linalg.norm(t0), 1e-9)
    t_dev = np.linalg.norm(t1 - alpha * t0) / (alpha * scale_t)
    assert t_dev <= TOL, f"{name}, alpha {alpha}: translations deviate {t_dev:.2e}"
    # rotations and intrinsics carry no scale
    np.testing.assert_allclose(out["cam_to_world"][:, :3, :3], base["cam_to_world"][:, :3, :3], atol=1e-4)
    # (a predicted K comes from the bf16 network: depth scaled by alpha in float32 differs from
    # alpha * depth in the last bit, which moves it by up to ~2e-4)
    np.testing.assert_allclose(out["K"], base["K"], rtol=1e-3)

    # points: error relative to each point's distance from its camera
    C = base["cam_to_world"][:, None, None, :3, 3]
    r = np.linalg.norm(base["points"].astype(np.float64) - C, axis=-1)
    p_dev = np.linalg.norm(out["points"].astype(np.float64) - alpha * base["points"], axis=-1) / (alpha * r)
    assert p_dev.max() <= TOL, f"{name}, alpha {alpha}: points deviate {p_dev.max():.2e}"


def test_given_inputs_are_respected(rec, scene):
    imgs, K, T, D = _inputs(scene, COMBOS["mixed: pose on views 0, 2; depth on view 1"])
    out = rec(imgs, K=K, cam_to_world=T, depth=D)
    for v in (0, 2):
        np.testing.assert_array_equal(out["K"][v], scene["K"][v])
        np.testing.assert_array_equal(out["cam_to_world"][v], scene["cam_to_world"][v])
    assert list(out["given"]["K"]) == [True, False, True]
    assert list(out["given"]["pose"]) == [True, False, True]
    assert list(out["given"]["depth"]) == [False, True, False]

    imgs, K, T, D = _inputs(scene, COMBOS["2 views, K + pose + depth"])
    out = rec(imgs, K=K, cam_to_world=T, depth=D)
    np.testing.assert_array_equal(out["K"], scene["K"][:2])
    np.testing.assert_array_equal(out["cam_to_world"], scene["cam_to_world"][:2])
    for v in range(2):
        ok = np.isfinite(D[v])
        assert ok.sum() > 100
        m = ev.depth_metrics(out["depth"][v], D[v], ok)
        assert m["d1.03"] >= 0.99, f"view {v}: output agrees with the given depth on {m['d1.03']:.3f} of its pixels"
        # the given depth also fixes the points: they lie on the given depth's rays
        P = ev.backproject(D[v], scene["K"][v], scene["cam_to_world"][v], np.float64)
        err = np.linalg.norm(out["points"][v][ok] - P[ok], axis=-1) / D[v][ok]
        assert np.median(err) < 0.01

    # 16-bit-millimetre-like input: 0 marks invalid, just like NaN
    d0 = np.nan_to_num(D[0], nan=0.0)
    out0 = rec([imgs[0]], K=[K[0]], depth=[d0])
    ok = d0 > 0
    assert ev.depth_metrics(out0["depth"][0], d0, ok)["d1.03"] >= 0.99


def test_filled_holes_are_less_confident_than_measured_pixels(rec, scene):
    """With depth given, the network is about as sure of its fill in the holes as of the
    measured pixels; the published confidence puts the holes below them (by the error
    factor measured for each kind of input), so a threshold drops fills before measurements."""
    from magp_ros.engine import confidence
    from magp_ros.engine.tuning import TUNING

    imgs, K, T, D = _inputs(scene, COMBOS["2 views, K + pose + depth"])   # realistic, sparse 3 %
    out = rec(imgs, K=K, cam_to_world=T, depth=D)
    for v, k in ((0, TUNING.fill_error_factor[1]), (1, TUNING.fill_error_factor[0])):
        valid = np.isfinite(D[v])
        assert 0 < valid.mean() < 1
        c = out["confidence"][v]
        assert (c >= 1).all()
        assert np.median(c[~valid]) < np.median(c[valid]) / 2, (v, np.median(c[~valid]), np.median(c[valid]))
    conf = np.full((4, 5), 40.0, np.float32)
    valid = np.zeros((4, 5), bool)
    valid[0] = True                                          # 25 %: dense input with holes
    f = confidence.filled_confidence(conf, valid)
    np.testing.assert_array_equal(f[valid], 40.0)
    np.testing.assert_allclose(f[~valid], 40.0 / TUNING.fill_error_factor[1], rtol=1e-6)
    valid[:] = False
    valid[0, 0] = True                                       # 5 %: sparse input
    f = confidence.filled_confidence(conf, valid)
    np.testing.assert_allclose(f[~valid], 40.0 / TUNING.fill_error_factor[0], rtol=1e-6)


def _overlapping_scene(kind, rig):
    """First held-out scene (from a fixed seed on) of that kind and rig whose two views share
    at least 20 % of view 0's pixels per gt."""
    for i in range(300, 400):
        s = sample_views(ev.HELDOUT_SEED_BASE + i, 2, W, H, kind)
        if s["rig"] == rig:
            src, dst = ev.covisible(s["depth"], s["K"], s["cam_to_world"], 0, 1)
            if len(src) >= 0.2 * W * H:
                return s, [(0, 1, src, dst)]
    raise AssertionError(f"no {kind} scene with a {rig} rig and overlapping views in the seed range")


@pytest.mark.parametrize("kind,rig", [("tabletop", "ring"), ("room", "ring")])
def test_cross_view_consistency_in_metres(rec, kind, rig):
    """Two views with camera and realistic depth: points of view 0 that view 1 also sees
    (per gt) and view 1's points for the same pixels land within 1 % of the scene depth of
    each other (median, in metres), on top of the nearest-pixel pairing floor."""
    s, pairs = _overlapping_scene(kind, rig)
    rng = np.random.default_rng(11)
    D = [simulate_depth_sensor(s["depth"][v], s["rgb"][v], rng, "realistic", normal=s["normal"][v], K=s["K"][v])
         for v in range(2)]
    out = rec(list(s["rgb"]), K=list(s["K"]), cam_to_world=list(s["cam_to_world"]), depth=D)
    gt_pts = np.stack([ev.backproject(s["depth"][v], s["K"][v], s["cam_to_world"][v], np.float64) for v in range(2)])
    floor = ev.cross_view_consistency(gt_pts, pairs)              # nearest-pixel rounding
    got = ev.cross_view_consistency(out["points"], pairs)
    med_depth = float(np.median(s["depth"]))
    assert got <= 0.01 * med_depth + floor, \
        f"{kind}/{rig}: median {got * 100:.2f} cm (gt floor {floor * 100:.2f} cm, depth {med_depth:.2f} m)"


# ----------------------------------------------------------------------------- bad input

def test_value_errors_name_the_view(rec, scene):
    img = scene["rgb"][0]
    K = scene["K"][0]
    T = scene["cam_to_world"][0]
    with pytest.raises(ValueError, match=r"view 1.*differs"):
        rec([img, img[:-8]])
    bad_K = K.copy()
    bad_K[0, 0] = 0.0
    with pytest.raises(ValueError, match=r"view 1: K is singular"):
        rec([img, img], K=[K, bad_K])
    with pytest.raises(ValueError, match=r"view 1: depth shape"):
        rec([img, img], depth=[None, np.ones((H // 2, W // 2), np.float32)])
    bad_T = T.copy()
    bad_T[0, 3] = np.nan
    with pytest.raises(ValueError, match=r"view 1: cam_to_world has non-finite"):
        rec([img, img], cam_to_world=[T, bad_T])
    bad_T = T.copy()
    bad_T[1, 3] = np.inf
    with pytest.raises(ValueError, match=r"view 2: cam_to_world has non-finite"):
        rec([img, img, img], cam_to_world=[T, T, bad_T])


def test_a_few_sparse_samples_are_not_lost_at_the_model_resolution(rec):
    """Samples so few that none sits on a pixel the nearest resize to the network's resolution
    picks (a view with a handful of triangulated features) still reach the network: the output
    is finite, keeps them, and takes its scale from them."""
    import cv2

    s = ev.heldout_scene(1)
    h, w = s["depth"].shape[1:]
    mw, mh = rec.model_size(w / h)
    picked_u = set(cv2.resize(np.arange(w, dtype=np.float32)[None].repeat(2, 0), (mw, 2),
                              interpolation=cv2.INTER_NEAREST)[0].astype(int).tolist())
    picked_v = set(cv2.resize(np.arange(h, dtype=np.float32)[:, None].repeat(2, 1), (2, mh),
                              interpolation=cv2.INTER_NEAREST)[:, 0].astype(int).tolist())
    us = [u for u in range(40, w - 40) if u not in picked_u][::25][:4]
    vs = [v for v in range(40, h - 40) if v not in picked_v][::25][:2]
    d = np.full((h, w), np.nan, np.float32)
    for u in us:
        for v in vs:
            d[v, u] = s["depth"][0][v, u]
    assert np.isfinite(d).sum() >= 6
    out = rec(list(s["rgb"]), depth=[d, None])
    assert np.isfinite(out["depth"]).all()
    np.testing.assert_allclose(out["depth"][0][np.isfinite(d)], d[np.isfinite(d)], rtol=1e-5)
    assert abs(ev.scale_error(out["depth"][:1], s["depth"][:1])[0]) < 0.3


def test_dpt_head_memory_layout_does_not_change_the_output(scene):
    # the Reconstructor keeps the DPT head's weights channels-last for speed; the numbers a
    # user gets must be those of the plain layout (fp32, where rounding would show)
    import torch
    r = Reconstructor(num_threads=1, bf16=False)
    args = dict(K=list(scene["K"][:2]), cam_to_world=list(scene["cam_to_world"][:2]),
                depth=[scene["sensor"][0], None])
    fast = r(list(scene["rgb"][:2]), **args)
    r.model.dpt_head.to(memory_format=torch.contiguous_format)
    plain = r(list(scene["rgb"][:2]), **args)
    np.testing.assert_allclose(fast["depth"], plain["depth"], rtol=1e-5)
    np.testing.assert_allclose(fast["confidence"], plain["confidence"], rtol=1e-5, atol=1e-6)


def test_reconstructor_keeps_working_in_a_forked_child(rec, scene):
    # depth is completed on a helper thread; a process forked from a user's (multiprocessing's
    # default start method on Linux) has no such thread and must not wait for it forever
    import os
    import signal
    args = dict(depth=[scene["sensor"][0]])
    ref = rec([scene["rgb"][0]], **args)["depth"]
    pid = os.fork()
    if pid == 0:                                    # child: exit code says whether it worked
        code = 2
        try:
            signal.alarm(60)                        # a hang ends it by SIGALRM
            code = 0 if np.array_equal(rec([scene["rgb"][0]], **args)["depth"], ref) else 1
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0, status


def test_bf16_inference_keeps_the_geometry_in_fp32():
    # Two views with K and poses and no depth, where triangulation finds nothing and the plane
    # sweep sets the scale. bf16 autocast used to round the relative poses the sweep warps with,
    # and this scene's depth then came out 12 % (median) away from the fp32 network's.
    s = sample_views(103, 2, 280, 280, "tabletop")
    kw = dict(K=list(s["K"]), cam_to_world=list(s["cam_to_world"]))
    a = Reconstructor(num_threads=1, bf16=False)(list(s["rgb"]), **kw)
    b = Reconstructor(num_threads=1, bf16=True)(list(s["rgb"]), **kw)
    assert a["rig_points"] == {} and b["rig_points"] == {}   # the sweep path, as intended
    rel = np.abs(b["depth"] / a["depth"] - 1)
    assert np.median(rel) < 0.005 and rel.max() < 0.03, (np.median(rel), rel.max())
