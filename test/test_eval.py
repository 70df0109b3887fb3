"""magp_eval: metric functions on hand-made arrays, the baselines on tiny cases, the held-out
split's seeds against training's, and the installed console script end to end."""

import json
import subprocess

import numpy as np
import pytest

from magp_ros.training import eval as ev
from magp_ros.training.synth import look_at, sample_views


# ----------------------------------------------------------------------------- metrics

def test_depth_metrics_known_answers():
    gt = np.array([1.0, 2.0, 2.0, 4.0])
    pred = np.array([1.0, 2.0, 4.0, 4.2])
    m = ev.depth_metrics(pred, gt)
    assert m["n"] == 4
    assert m["abs"] == pytest.approx((0 + 0 + 2 + 0.2) / 4)
    assert m["absrel"] == pytest.approx((0 + 0 + 1 + 0.05) / 4)
    assert m["d1.03"] == pytest.approx(2 / 4)      # 4.2/4 = 1.05 is outside 1.03
    assert m["d1.25"] == pytest.approx(3 / 4)      # 4/2 = 2 is outside 1.25
    # the ratio is symmetric: under-estimating by the same factor counts the same
    assert ev.depth_metrics(gt / 1.1, gt)["d1.03"] == 0.0
    assert ev.depth_metrics(gt / 1.1, gt)["d1.25"] == 1.0


def test_depth_metrics_mask_and_invalid_gt():
    gt = np.array([[1.0, np.nan], [0.0, 2.0]])
    pred = np.array([[1.5, 1.0], [1.0, 2.0]])
    m = ev.depth_metrics(pred, gt)
    assert m["n"] == 2 and m["abs"] == pytest.approx(0.25)
    m = ev.depth_metrics(pred, gt, mask=np.array([[False, True], [True, True]]))
    assert m["n"] == 1 and m["abs"] == 0.0
    empty = ev.depth_metrics(pred, gt, mask=np.zeros((2, 2), bool))
    assert empty["n"] == 0 and np.isnan(empty["abs"])
    # a non-positive prediction is never an inlier
    assert ev.depth_metrics(np.array([0.0, -1.0]), np.array([1.0, 1.0]))["d1.25"] == 0.0


def test_point_metrics_relative_to_distance_from_camera():
    centre = np.array([1.0, 2.0, 3.0])
    dirs = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0.6, 0.8, 0]])
    gt = centre + 10.0 * dirs                                  # 10 m from the camera
    off = np.array([0.0, 0.2, 0.0])
    m = ev.point_metrics(gt + off, gt, centre)
    assert m["abs"] == pytest.approx(0.2)
    assert m["absrel"] == pytest.approx(0.02)
    assert m["d1.03"] == 1.0 and m["d1.25"] == 1.0
    m = ev.point_metrics(gt + 5 * off, gt, centre)              # 1 m = 10 % of the distance
    assert m["absrel"] == pytest.approx(0.1)
    assert m["d1.03"] == 0.0 and m["d1.25"] == 1.0
    m = ev.point_metrics(gt + 15 * off, gt, centre)             # 30 %
    assert m["d1.25"] == 0.0


def test_scale_error_and_median_alignment():
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.5, 3.0, (2, 10, 12))
    assert ev.scale_error(1.2 * gt, gt) == pytest.approx((0.2, 0.2))
    assert ev.median_align(3.0 * gt, gt) == pytest.approx(1 / 3)
    aligned = 3.0 * gt * ev.median_align(3.0 * gt, gt)
    assert ev.depth_metrics(aligned, gt)["abs"] == pytest.approx(0.0, abs=1e-12)


def _rot_y(deg):
    a = np.radians(deg)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    return T


def test_relative_pose_errors_known_answers():
    T0 = look_at([0.5, -1.0, 1.0], [0, 0, 0])
    T1 = look_at([-0.5, -1.0, 1.2], [0, 0.1, 0])
    gt = np.stack([T0, T1])
    assert ev.relative_pose_errors(gt, gt, 0, 1) == pytest.approx((0.0, 0.0, 0.0), abs=1e-5)
    # the same rig placed elsewhere in the world: relative errors unchanged
    W = _rot_y(30.0)
    W[:3, 3] = [3, 4, 5]
    moved = W[None] @ gt
    assert ev.relative_pose_errors(moved, gt, 0, 1) == pytest.approx((0.0, 0.0, 0.0), abs=1e-5)
    # view 1 turned 3 deg about its own y axis, moved 0.1 m along its x: 3 deg, 0.1 m
    bad = gt.copy()
    bad[1] = bad[1] @ _rot_y(3.0)
    bad[1, :3, 3] += 0.1 * bad[1, :3, 0]
    rot, trans, _ = ev.relative_pose_errors(bad, gt, 0, 1)
    assert rot == pytest.approx(3.0, abs=1e-6)
    assert trans == pytest.approx(0.1, abs=1e-9)
    assert ev.rotation_angle_deg(_rot_y(-170.0)[:3, :3]) == pytest.approx(170.0)


def test_rig_record_scores_only_the_views_the_rig_has_to_supply():
    """The partly given rigs: depth is scored on the views given no depth, poses on the views
    given no camera; the depth camera's own view (output = its input) must not dilute them."""
    s = sample_views(5, 3, 32, 24, "tabletop")
    gt = s["depth"].astype(np.float32)
    out = {"depth": np.stack([gt[0], 1.5 * gt[1], gt[2]]), "cam_to_world": s["cam_to_world"].copy()}
    out["cam_to_world"][2] = out["cam_to_world"][2] @ _rot_y(7.0)
    r = ev.rig_scene_record(out, s, cams=(True, True, False), deps=(True, False, False))
    # views 1 (50 % too far) and 2 (exact) pooled: half the pixels within 25 %
    assert r["depth_no_input"]["d1.25"] == pytest.approx(0.5)
    assert r["depth_unposed"]["d1.25"] == pytest.approx(1.0)
    assert r["rot_err_deg"] == [pytest.approx(7.0, abs=1e-6)]
    S = ev.summarise_rigs([{"settings": {n: r for n, _, _ in ev.rig_settings()}}])
    name = ev.rig_settings()[1][0]
    assert S[name]["rot_err_deg_median"] == pytest.approx(7.0, abs=1e-6) and S[name]["rot_err_frac_le5"] == 0.0
    all_posed = ev.rig_scene_record(out, s, cams=(True, True, True), deps=(True, False, False))
    assert "rot_err_deg" not in all_posed


def test_covisibility_and_cross_view_consistency():
    s = sample_views(ev.HELDOUT_SEED_BASE + 5, 2, 96, 72, "tabletop")
    src, dst = ev.covisible(s["depth"], s["K"], s["cam_to_world"], 0, 1)
    assert len(src) > 0.1 * 96 * 72, "the rig's views should overlap"
    pts = np.stack([ev.backproject(s["depth"][v], s["K"][v], s["cam_to_world"][v], np.float64) for v in range(2)])
    pairs = [(0, 1, src, dst)]
    floor = ev.cross_view_consistency(pts, pairs)
    # nearest-pixel pairing of gt points: well under a pixel footprint (~1 cm here)
    assert floor < 0.01 * np.median(s["depth"])
    shifted = pts.copy()
    shifted[1] += [0.3, 0.0, 0.4]                               # view 1's cloud 0.5 m off
    assert ev.cross_view_consistency(shifted, pairs) == pytest.approx(0.5, abs=2 * floor + 1e-6)
    assert np.isnan(ev.cross_view_consistency(pts, [(0, 1, src[:0], dst[:0])]))


# ----------------------------------------------------------------------------- baselines

def test_nn_fill_takes_the_nearest_valid_pixel():
    rng = np.random.default_rng(1)
    h, w = 40, 50
    truth = rng.uniform(0.5, 5.0, (h, w)).astype(np.float32)
    keep = rng.random((h, w)) < 0.04
    d = np.where(keep, truth, np.nan).astype(np.float32)
    filled = ev.nn_fill(d)
    assert np.all(np.isfinite(filled))
    np.testing.assert_array_equal(filled[keep], truth[keep])     # measured pixels untouched
    # every filled pixel's value comes from a valid pixel at (about) the nearest distance
    vy, vx = np.nonzero(keep)
    yy, xx = np.mgrid[0:h, 0:w]
    dist = np.hypot(yy[..., None] - vy, xx[..., None] - vx)      # (h,w,N)
    best = dist.min(-1)
    src = np.abs(truth[vy, vx][None, None, :] - filled[..., None]) == 0
    chosen = np.where(src, dist, np.inf).min(-1)
    assert np.all(chosen <= best * 1.05 + 0.5)                   # the 5x5 mask's L2 is approximate
    assert np.mean(chosen == best) > 0.95
    # nothing to fill from: unchanged
    assert np.all(np.isnan(ev.nn_fill(np.full((4, 4), np.nan, np.float32))))


def _textured_pair(d_px, h=96, w=160, seed=2):
    """A rectified pair looking at a fronto-parallel textured plane: right = left shifted."""
    import cv2

    rng = np.random.default_rng(seed)
    tex = cv2.resize(rng.integers(0, 256, (h // 2, (w + d_px) // 2 + 1), dtype=np.uint8), None, fx=2, fy=2,
                     interpolation=cv2.INTER_LINEAR)[:h]
    left = tex[:, :w]
    right = tex[:, d_px:d_px + w]                                # right camera at +x sees the plane shifted left
    return np.repeat(left[..., None], 3, -1), np.repeat(right[..., None], 3, -1)


def test_sgbm_recovers_the_depth_of_a_plane():
    left, right = _textured_pair(8)
    fx, b = 100.0, 0.1                                           # 8 px -> 1.25 m
    d = ev.sgbm_depth(left, right, fx, b, min_depth=0.25)
    valid = np.isfinite(d)
    assert valid.mean() > 0.5
    assert np.median(d[valid]) == pytest.approx(1.25, rel=0.02)
    # stereo_baseline gates on the rig and handles view 1 on either side
    K = np.array([[fx, 0, 79.5], [0, fx, 47.5], [0, 0, 1]])
    T0 = np.eye(4)
    T1 = np.eye(4)
    T1[0, 3] = b
    d01 = ev.stereo_baseline(np.stack([left, right]), np.stack([K, K]), np.stack([T0, T1]))
    assert np.nanmedian(d01) == pytest.approx(1.25, rel=0.02)
    d10 = ev.stereo_baseline(np.stack([right, left]), np.stack([K, K]), np.stack([T1, T0]))
    assert np.nanmedian(d10) == pytest.approx(1.25, rel=0.02)
    assert ev.stereo_baseline(np.stack([left, right]), np.stack([K, K]), np.stack([T0, T1 @ _rot_y(2.0)])) is None


def test_rectified_pair_gate():
    stereo = next(s for s in (sample_views(ev.HELDOUT_SEED_BASE + i, 2, 64, 48) for i in range(40))
                  if s["rig"] == "stereo")
    K, T = stereo["K"], stereo["cam_to_world"]
    ok, b, right = ev.rectified_pair(K[0], K[1], T[0], T[1])
    assert ok and right
    assert b == pytest.approx(np.linalg.norm(T[1][:3, 3] - T[0][:3, 3]))
    assert not ev.rectified_pair(K[0], K[1], T[0], T[1] @ _rot_y(0.5))[0]       # rotated
    fwd = T[1].copy()
    fwd[:3, 3] += 0.05 * T[0][:3, 2]                                             # offset along z
    assert not ev.rectified_pair(K[0], K[1], T[0], fwd)[0]
    K1 = K[1].copy()
    K1[0, 0] *= 1.1
    assert not ev.rectified_pair(K[0], K1, T[0], T[1])[0]                        # other lens
    other = next(s for s in (sample_views(ev.HELDOUT_SEED_BASE + i, 2, 64, 48) for i in range(40))
                 if s["rig"] == "ring")
    assert not ev.rectified_pair(other["K"][0], other["K"][1], other["cam_to_world"][0], other["cam_to_world"][1])[0]


def test_median_training_depth_is_the_median_of_its_own_seed_range():
    med = ev.median_training_depth(n_samples=3, width=32, height=24)
    vals = np.concatenate([sample_views(ev.MEDIAN_SEED_BASE + i, 2, 32, 24)["depth"].ravel() for i in range(3)])
    assert med == pytest.approx(float(np.median(vals)))
    assert 0.2 < med < 10.0


def test_heldout_seeds_are_disjoint_from_training(monkeypatch):
    """Run training's own batch maker and record the scene seeds it draws."""
    import magp_ros.training.synth
    from magp_ros.training import train

    seen = []
    real = magp_ros.training.synth.sample_views

    def recording(seed, *a, **k):
        seen.append(int(seed))
        return real(seed, *a, **k)

    monkeypatch.setattr(magp_ros.training.synth, "sample_views", recording)
    cfg = train.TrainConfig(batch=2, sizes=[[32, 24]], views=[2])
    for step in (0, 1, 10 ** 6):
        train.make_batch(cfg.seed * 1_000_003 + step, cfg)
    assert len(seen) == 6
    assert max(seen) < ev.HELDOUT_SEED_BASE
    assert ev.HELDOUT_SEED_BASE + 10 ** 8 < ev.MEDIAN_SEED_BASE                 # eval ranges apart too
    assert ev.heldout_scene(0, 1, 16, 12)["kind"] == "tabletop"
    assert [ev.heldout_scene(i, 1, 16, 12)["kind"] for i in range(1, 4)] == ["bin", "shelf", "room"]


def test_heldout_scenes_with_sensor_noise_are_the_same_scenes_with_noise():
    """--rgb-noise: the same held-out scene and cameras, its images with Gaussian noise of the
    asked std, the same noise on every run."""
    clean = ev.heldout_scene(5, 2, 64, 48)
    noisy = ev.heldout_scene(5, 2, 64, 48, rgb_noise=2.0)
    np.testing.assert_array_equal(noisy["cam_to_world"], clean["cam_to_world"])
    np.testing.assert_array_equal(noisy["depth"], clean["depth"])
    np.testing.assert_array_equal(noisy["rgb"], ev.heldout_scene(5, 2, 64, 48, rgb_noise=2.0)["rgb"])
    diff = noisy["rgb"].astype(float) - clean["rgb"].astype(float)
    assert 1.5 < diff.std() < 2.5, diff.std()


# ----------------------------------------------------------------------------- end to end

def test_magp_eval_runs_end_to_end_and_writes_json(magp_executable, ros_env, tmp_path):
    md = tmp_path / "report.md"
    proc = subprocess.run([magp_executable("magp_eval"), "--n", "2", "--threads", "1", "--median-samples", "2", "--msea-n", "1",
                           "--rig-n", "1", "--families", "1", "--out", str(md)], env=ros_env, capture_output=True,
                          text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads((tmp_path / "report.json").read_text())
    S = report["summary"]
    assert report["meta"]["n"] == 2 and len(report["scenes"]) == 2
    assert set(S["settings"]) == {n for n, _, _ in ev.settings()}
    for name, s in S["settings"].items():
        for key in ("abs", "absrel", "d1.03", "d1.25"):
            assert s["depth"][key] is not None and s["points"][key] is not None, (name, key)
        assert 0 <= s["depth"]["d1.25"] <= 1
    # where the input depth is dense, the output is that depth
    assert S["settings"]["image+depth (dense)"]["depth"]["d1.03"] > 0.99
    for b in ("median training depth", "NN fill (sparse)", "NN fill (realistic)"):
        assert S["baselines"][b]["depth"]["abs"] > 0
    # MSEA: relative metrics do not move when inputs and gt are scaled together
    for key in ("t", "D"):
        rels = [S["msea"][key][str(a)]["depth"]["absrel"] for a in ev.MSEA_ALPHAS]
        assert np.ptp(rels) <= 0.005 * max(rels)
    assert all(t["pass"] in (True, False) for t in S["targets"]) and len(S["targets"]) >= 8
    # images alone carry no scale: their cross-view distance also after the aligned points' factor
    for r in report["scenes"]:
        im = r["settings"]["image"]
        assert im["points_aligned_factor"] > 0
        if im["consistency_m"] is not None:
            assert im["consistency_aligned_m"] == pytest.approx(im["points_aligned_factor"] * im["consistency_m"], rel=1e-9)
    # the partly given 3-view rigs: one scene, every setting scored
    assert set(S["rigs"]) == {n for n, _, _ in ev.rig_settings()} and len(report["rig_scenes"]) == 1
    for name, s in S["rigs"].items():
        assert 0 <= s["depth_no_input"]["d1.25"] <= 1, name
    assert S["rigs"]["RGB-D head + 2 unposed RGB"]["rot_err_deg_median"] is not None
    text = md.read_text()
    assert text.strip() in proc.stdout                          # the same tables on stdout
    assert "| image, points aligned (one factor per scene) |" in text
    for heading in ("## Depth (metric, all pixels)", "## Points", "## MSEA ablation", "## Rigs of 3 views", "## Targets",
                    "## In-family, out-of-family and real"):
        assert heading in text
    # the families table: one in-family and one out-of-family scene, each view judged
    fam = S["families"]
    assert fam["in-family"]["scenes"] == 1 and fam["out-of-family"]["scenes"] == 1
    for f in ("in-family", "out-of-family"):
        assert fam[f]["views"] == 2 and 0 <= fam[f]["d1.25"] <= 1
        assert all(v["reliable"] in (True, False) for r in report["family_scenes"][f] for v in r["views"])
    assert not (tmp_path / "report.md.incomplete").exists()
    assert "PASS" in text or "FAIL" in text

