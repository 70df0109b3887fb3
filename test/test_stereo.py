"""magp_ros.engine.rig.stereo: dense depth of a posed stereo pair, against the synthetic ground truth.
Which pairs count as stereo, that the depth is metric and exact where matched (rectified and
toed-in pairs alike), that it scales with the baseline, and what the Reconstructor makes of it."""

import numpy as np
import pytest

from magp_ros.training import eval as ev
from magp_ros.engine.rig import stereo
from magp_ros.engine.rig import triangulate as tri
from magp_ros.engine.reconstructor import Reconstructor
from magp_ros.engine.rig.depth import rig_depth
from magp_ros.training.synth import look_at, render, sample_scene


def _pair_depth(rgb, K, T, a=0, b=1, z_min=None):
    """(depth of view a, depth of view b) from matching the pair, or None."""
    (ga, fa), (gb, _) = tri.grey_image(rgb[a]), tri.grey_image(rgb[b])
    return stereo.pair_depth(ga, gb, fa, K[a], K[b], T[a], T[b], (rgb[a].shape[:2], rgb[b].shape[:2]), z_min)


def _errors(z, gt):
    m = np.isfinite(z)
    return m.mean(), np.abs(z[m] / gt[m] - 1)


def test_only_side_by_side_pairs_are_stereo():
    kinds = {}
    for i in range(12):
        s = ev.heldout_scene(i)
        T = s["cam_to_world"]
        left_right, right_left = stereo.side_by_side(T[0], T[1]), stereo.side_by_side(T[1], T[0])
        kinds.setdefault(s["rig"], set()).add((left_right, right_left))
    # the synthetic stereo rigs put view 1 on view 0's right; head + wrist, ring and moving
    # wrist pairs look at the scene from different directions and are refused both ways
    assert kinds["stereo"] == {(True, False)}
    for rig in ("head+wrist", "ring", "wrist"):
        assert kinds.get(rig, {(False, False)}) == {(False, False)}, rig


def test_a_forward_baseline_or_a_vertical_one_is_not_stereo():
    T0 = np.eye(4)
    T1 = np.eye(4)
    T1[:3, 3] = [0.02, 0, 0.1]                    # mostly along the view: epipole in the image
    assert not stereo.side_by_side(T0, T1)
    T1[:3, 3] = [0.02, 0.1, 0]                    # above / below rather than beside
    assert not stereo.side_by_side(T0, T1)
    T1[:3, 3] = [0.1, 0.02, 0.01]
    assert stereo.side_by_side(T0, T1) and not stereo.side_by_side(T1, T0)


@pytest.mark.parametrize("i", [0, 5, 13])
@pytest.mark.parametrize("view", [0, 1])
def test_pair_depth_is_metric_on_rectified_pairs(i, view):
    # each view's own pixels are matched, the right view's as the left of the mirrored pair
    s = ev.heldout_scene(i)
    assert s["rig"] == "stereo"
    frac, e = _errors(_pair_depth(s["rgb"], s["K"], s["cam_to_world"])[view], s["depth"][view])
    # (sub-pixel disparities at a 160-300 px focal length: about 1 % where matched)
    assert frac > 0.4, frac
    assert np.median(e) < 0.015, np.median(e)
    assert np.mean(e < 0.05) > 0.9, np.mean(e < 0.05)
    assert np.mean(e > 0.25) < 0.05, np.mean(e > 0.25)


def _toed_in_pair(seed=3):
    """A stereo head whose cameras are not rectified: different intrinsics, the right camera
    turned about 3 degrees inward (toward a point 7 cm left of straight ahead, 1.24 m away)
    and rolled 2 degrees."""
    rng = np.random.default_rng(seed)
    scene = sample_scene(rng, "tabletop")
    K0 = np.array([[260.0, 0, 158], [0, 262, 121], [0, 0, 1]])
    K1 = np.array([[240.0, 0, 163], [0, 239, 118], [0, 0, 1]])
    eye, target = np.array([0.0, -0.9, 0.9]), np.array([0.0, 0.0, 0.05])
    T0 = look_at(eye, target)
    T1 = look_at(eye + T0[:3, 0] * 0.1, target + T0[:3, 0] * 0.03, roll=np.radians(2))
    views = [render(scene, K, T, 320, 240, rng=rng) for K, T in ((K0, T0), (K1, T1))]
    return [v["rgb"] for v in views], [K0, K1], [T0, T1], [v["depth"] for v in views]


def test_pair_depth_rectifies_a_toed_in_pair_with_the_given_cameras():
    rgb, K, T, gt = _toed_in_pair()
    for view, z in enumerate(_pair_depth(rgb, K, T)):
        frac, e = _errors(z, gt[view])
        assert frac > 0.4, (view, frac)
        assert np.median(e) < 0.015, (view, np.median(e))
        assert np.mean(e < 0.05) > 0.85, (view, np.mean(e < 0.05))
        assert np.mean(e > 0.25) < 0.05, (view, np.mean(e > 0.25))
    # the wrong view order is no stereo pair
    assert _pair_depth(rgb, K, T, 1, 0) is None


def test_pair_depth_scales_with_the_baseline():
    s = ev.heldout_scene(1)
    K, T = s["K"], s["cam_to_world"].copy()
    T2 = T.copy()
    T2[:, :3, 3] *= 2.5
    for z, z2 in zip(_pair_depth(s["rgb"], K, T, z_min=0.3), _pair_depth(s["rgb"], K, T2, z_min=0.75)):
        np.testing.assert_array_equal(np.isfinite(z), np.isfinite(z2))
        m = np.isfinite(z)
        np.testing.assert_allclose(z2[m], 2.5 * z[m], rtol=1e-5)


def test_rig_depth_of_a_stereo_pair_is_dense_and_the_output_follows_it():
    s = ev.heldout_scene(5)
    K, T, gt = list(s["K"]), list(s["cam_to_world"]), s["depth"]
    rd = rig_depth(list(s["rgb"]), K, T, [None, None])
    for v in (0, 1):                               # each view its own, completed by its partner's
        frac, e = _errors(rd[v][0], gt[v])
        assert frac > 0.4 and np.median(e) < 0.015, (v, frac, np.median(e))
    out = Reconstructor(num_threads=1)(list(s["rgb"]), K=K, cam_to_world=T)
    r = np.maximum(out["depth"] / gt, gt / out["depth"])
    # (features alone, before the pair's matching: 0.66 and 0.916)
    assert np.mean(r < 1.03) > 0.8, np.mean(r < 1.03)
    assert np.mean(r < 1.25) > 0.94, np.mean(r < 1.25)


@pytest.mark.parametrize("w,h", [(1, 1), (4, 3), (16, 12), (8, 64), (33, 20)])
def test_tiny_posed_pairs_are_no_error(w, h):
    # a stereo pair too small for any disparity range gets no matching, and no exception
    rng = np.random.default_rng(0)
    ims = [rng.integers(0, 255, (h, w, 3), dtype=np.uint8) for _ in range(2)]
    K = np.array([[w * 1.0, 0, (w - 1) / 2], [0, w * 1.0, (h - 1) / 2], [0, 0, 1]])
    T1 = np.eye(4)
    T1[0, 3] = 0.1
    out = Reconstructor(num_threads=1)(ims, K=[K, K], cam_to_world=[np.eye(4), T1])
    assert out["depth"].shape == (2, h, w) and np.isfinite(out["depth"]).all()


def test_a_third_camera_on_the_bar_keeps_its_own_triangulated_depth():
    # three cameras on one bar: views 0 and 1 form the stereo pair; view 2, right of view 1,
    # gets the pair's depth carried in and its own triangulated features where none landed
    rng = np.random.default_rng(4)
    scene = sample_scene(rng, "tabletop")
    K = np.array([[260.0, 0, 159.5], [0, 260.0, 119.5], [0, 0, 1]])
    T0 = look_at(np.array([0.0, -0.9, 0.9]), np.array([0.0, 0.0, 0.05]))
    Ts = [T0.copy() for _ in range(3)]
    for k in (1, 2):
        Ts[k][:3, 3] = T0[:3, 3] + T0[:3, 0] * 0.08 * k
    views = [render(scene, K, T, 320, 240, rng=rng) for T in Ts]
    rgb = [v["rgb"] for v in views]
    rd = rig_depth(rgb, [K] * 3, Ts, [None] * 3)
    carried = tri.carried_depth([K] * 3, Ts, [rd[0][0], rd[1][0], None], 2, (240, 320))
    own = np.isfinite(rd[2][0]) & ~np.isfinite(carried)
    assert own.sum() >= 20, own.sum()
    frac, e = _errors(np.where(own, rd[2][0], np.nan), views[2]["depth"])
    assert np.median(e) < 0.03, np.median(e)


def test_a_pair_matched_at_the_wrong_disparity_is_caught_by_its_features():
    from magp_ros.engine.rig.depth import agrees_with_features, feature_ratios
    from magp_ros.engine.tuning import TUNING

    def agrees(depth, uv, z):
        return agrees_with_features(feature_ratios(depth, uv, z))

    h, w = 48, 64
    rng = np.random.default_rng(0)
    gt = rng.uniform(1.0, 3.0, (h, w)).astype(np.float32)
    r, c = np.divmod(rng.choice(h * w, 40, replace=False), w)   # 40 features, distinct pixels
    uv = np.column_stack([c, r]).astype(np.float64)
    z = gt[r, c].astype(np.float64)
    assert agrees(gt, uv, z)
    assert agrees(gt * 1.1, uv, z)                  # a small bias: the features' scale fixes it
    assert not agrees(gt * 0.6, uv, z)              # rows matched too far
    half = gt.copy()
    half[:, : w // 2] *= 0.6                        # wrong on the left half: the majority decides
    assert agrees(half, uv, z) == (np.mean(uv[:, 0] >= w // 2 - 0.5) > 0.5)
    few = np.full_like(gt, np.nan)
    few[r[: TUNING.tri_min_points - 1], c[: TUNING.tri_min_points - 1]] = z[: TUNING.tri_min_points - 1]
    assert not agrees(few, uv, z)                   # too few to tell: not verified


def test_an_out_of_family_pair_that_semi_global_matching_gets_wrong_is_not_published_as_reliable():
    # an independent renderer's corridor, where the pair's rows match at about 1.6x the true
    # disparity on both views: either the views' depth holds its scale, or they say it does not
    from magp_ros.training.oof import KINDS, SPLITS, generate

    s = generate(SPLITS["test"] + 32, KINDS[32 % len(KINDS)], "stereo", True, 192, 256)
    out = Reconstructor(num_threads=1)(list(s["images"]), K=list(s["K"]), cam_to_world=list(s["cam_to_world"]))
    for v in range(2):
        gt = s["depth"][v]
        m = np.isfinite(gt) & (gt > 0)
        off = abs(float(np.median(out.depth[v][m] / gt[m])) - 1)
        assert off <= 0.25 or not out.scale_reliable[v], (v, off)
