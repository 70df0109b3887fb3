"""magp_ros.engine.rig.relpose: relative pose of views given without extrinsics, from matched features,
checked against the synthetic ground truth; and the Reconstructor using it."""

import numpy as np
import pytest

from magp_ros.training import eval as ev
from magp_ros.engine.rig import relpose
from magp_ros.engine.reconstructor import Reconstructor


def _gt(s):
    T = np.linalg.inv(s["cam_to_world"][0]) @ s["cam_to_world"][1]      # camera 1 in camera 0
    return T[:3, :3], T[:3, 3]


def _depths(s, i, mode="realistic"):
    return list(ev.sensor_depths(s, ev.HELDOUT_SEED_BASE + i)[mode])


def test_with_depth_and_unknown_K_rotation_within_5_deg():
    rot, trans, focal = [], [], []
    for i in (3, 7, 9, 12, 16, 20, 25, 28):          # head+wrist, wrist, ring: 37-110 deg apart
        s = ev.heldout_scene(i)
        R, t = _gt(s)
        D = _depths(s, i)
        r = relpose.relative_pose(s["rgb"][0], s["rgb"][1], D[0], D[1])
        assert r is not None and r["reliable"] and r["metric"], (i, r)
        rot.append(ev.rotation_angle_deg(r["R"].T @ R))
        trans.append(np.linalg.norm(r["t"] - t) / np.linalg.norm(t))    # metres, from the depth
        focal.append(abs(r["K1"][0, 0] / s["K"][1][0, 0] - 1))
    # measured: median 2.0 deg (max 5.5), translation 9 %, focal 3 %
    assert np.median(rot) < 3.0 and max(rot) < 10.0, rot
    assert np.median(trans) < 0.15, trans
    assert np.median(focal) < 0.08, focal


def test_with_K_and_images_only_rotation_and_direction():
    s = ev.heldout_scene(9)
    R, t = _gt(s)
    r = relpose.relative_pose(s["rgb"][0], s["rgb"][1], K0=s["K"][0], K1=s["K"][1])
    assert r["reliable"] and not r["metric"]
    assert ev.rotation_angle_deg(r["R"].T @ R) < 3.0
    assert np.degrees(np.arccos(np.clip(r["t"] @ t / np.linalg.norm(t), -1, 1))) < 10.0
    np.testing.assert_array_equal(r["K1"], s["K"][1])                    # given K is kept


def test_depth_in_one_view_poses_the_other_by_pnp_with_its_focal_unknown():
    """A posed RGB-D camera and an RGB camera added without calibration: the RGB camera's pose
    and focal length come from its matches to the depth camera's back-projected points (PnP).
    Two cameras looking at one spot leave the focal length unobservable from the epipolar
    geometry, which is what the images-only path had to use."""
    rot, trans, focal, rot_img = [], [], [], []
    for i in (3, 7, 9, 12, 16, 20, 25, 28):
        s = ev.heldout_scene(i)
        R, t = _gt(s)
        D = _depths(s, i)
        r = relpose.relative_pose(s["rgb"][0], s["rgb"][1], D[0], None, K0=s["K"][0])
        assert r is not None and r["reliable"] and r["metric"], (i, r)
        np.testing.assert_array_equal(r["K0"], s["K"][0])                # given K is kept
        rot.append(ev.rotation_angle_deg(r["R"].T @ R))
        trans.append(np.linalg.norm(r["t"] - t) / np.linalg.norm(t))    # metres, from the depth
        focal.append(abs(r["K1"][0, 0] / s["K"][1][0, 0] - 1))
        f = relpose.features(s["rgb"][0]), relpose.features(s["rgb"][1])
        m = relpose.match(f[0][1], f[1][1])
        greys = [relpose.triangulate.grey_image(x, None)[0] for x in s["rgb"][:2]]
        img = relpose.pose_from_images(f[0][0][m[:, 0]], f[1][0][m[:, 1]], (s["rgb"][0].shape[:2],) * 2, greys, s["K"][0])
        rot_img.append(ev.rotation_angle_deg(img["R"].T @ R) if img else 180.0)
        # the depth in view 1 instead: the same estimate, from the other side
        r1 = relpose.relative_pose(s["rgb"][0], s["rgb"][1], None, D[1], K1=s["K"][1])
        assert r1["metric"] and ev.rotation_angle_deg(r1["R"].T @ R) < max(5.0, 2 * rot[-1]), i
    # measured: median 0.2 deg (max 4.2; the images path 2.7), translation 1.7 %, focal 0.6 %
    assert np.median(rot) < 1.0 and max(rot) < 8.0, rot
    assert np.median(rot) < 0.5 * np.median(rot_img), (rot, rot_img)
    assert np.median(trans) < 0.05, trans
    assert np.median(focal) < 0.03, focal


def test_metric_translation_scales_with_the_depth():
    s = ev.heldout_scene(9)
    D = _depths(s, 9)
    a = relpose.relative_pose(s["rgb"][0], s["rgb"][1], D[0], D[1])
    b = relpose.relative_pose(s["rgb"][0], s["rgb"][1], D[0] * 3, D[1] * 3)
    np.testing.assert_allclose(b["R"], a["R"], atol=1e-9)
    np.testing.assert_allclose(b["t"], 3 * a["t"], rtol=1e-6)
    a = relpose.relative_pose(s["rgb"][0], s["rgb"][1], D[0], None, K0=s["K"][0])      # PnP
    b = relpose.relative_pose(s["rgb"][0], s["rgb"][1], D[0] * 3, None, K0=s["K"][0])
    assert a["metric"] and b["metric"]
    np.testing.assert_allclose(b["R"], a["R"], atol=1e-6)
    np.testing.assert_allclose(b["t"], 3 * a["t"], rtol=1e-5)


def test_textureless_views_give_no_estimate():
    flat = np.full((120, 160, 3), 90, np.uint8)
    r = relpose.relative_pose(flat, flat.copy())
    assert r is None or not r["reliable"]


def test_reconstructor_poses_views_without_extrinsics():
    """Image + depth, no camera input (the eval's image+depth setting): the predicted relative
    rotation over held-out wide-baseline scenes is within a few degrees; the camera head alone
    is ~50 deg off on the same scenes."""
    on, off = Reconstructor(num_threads=1), Reconstructor(num_threads=1, relpose=False)
    e_on, e_off = [], []
    for i in (3, 7, 9, 12, 16, 20, 25, 28):
        s = ev.heldout_scene(i)
        R, _ = _gt(s)
        D = _depths(s, i)
        for rec, errs in ((on, e_on), (off, e_off)):
            o = rec(list(s["rgb"]), depth=D)
            Rp = (np.linalg.inv(o["cam_to_world"][0]) @ o["cam_to_world"][1])[:3, :3]
            errs.append(ev.rotation_angle_deg(Rp.T @ R))
        assert np.allclose(o["cam_to_world"][0], np.eye(4))                   # view 0 is the frame
    assert np.median(e_on) < 5.0, e_on
    assert np.median(e_off) > 20.0, e_off              # what the fallback alone would give


def test_degenerate_matches_do_not_raise():
    """OpenCV's USAC asserts (cv2.error) instead of failing on some match sets: this shelf
    scene's 425 image-only matches made findFundamentalMat raise, which crashed a token run.
    The estimate is then missing, and the Reconstructor keeps the camera head's pose."""
    from magp_ros.training.synth import sample_views

    s = sample_views(2_000_000_014, 2, 192, 144, "shelf")
    r = relpose.relative_pose(s["rgb"][0], s["rgb"][1])
    assert r is None or isinstance(r["reliable"], bool)
    out = Reconstructor(num_threads=1)(list(s["rgb"]))
    assert np.isfinite(out["cam_to_world"]).all()


def test_a_view_without_depth_or_extrinsics_takes_metres_from_its_neighbours_depth():
    """A head RGB-D camera and a wrist RGB camera without extrinsics: the wrist's pose comes from
    the images, known only up to scale, and its translation's length from the head's depth at
    the matches. The wrist's depth (triangulated with that pose) then has the right scale too.
    With the network's guess of the length, both were off by 30-100 %."""
    rec = Reconstructor(num_threads=1)
    t_err, s_err = [], []
    for i in range(16):
        s = ev.heldout_scene(i)
        head_depth = ev.sensor_depths(s, ev.HELDOUT_SEED_BASE + i)["realistic"][0]
        o = rec(list(s["rgb"]), depth=[head_depth, None])
        t_gt = (np.linalg.inv(s["cam_to_world"][0]) @ s["cam_to_world"][1])[:3, 3]
        t = (np.linalg.inv(o["cam_to_world"][0]) @ o["cam_to_world"][1])[:3, 3]
        t_err.append(abs(np.linalg.norm(t) / np.linalg.norm(t_gt) - 1))
        s_err.append(ev.scale_error(o["depth"][1:], s["depth"][1:])[0])
    assert np.median(t_err) < 0.4, np.round(t_err, 2)
    assert np.median(s_err) < 0.1, np.round(s_err, 2)


def test_a_view_without_extrinsics_is_posed_against_whichever_posed_view_it_sees_best():
    """Two posed RGB-D cameras and a third camera without calibration that shares too little
    with the first to be posed from it (under 12 matches), but plenty with the second: it is
    posed from the second. Matched against the reference view only, it kept the camera head's
    pose, 29 deg off."""
    s = ev.heldout_scene(1_000_000 + 6000, 3)                     # head+wrist tabletop, 3 views
    T = s["cam_to_world"]
    D = [s["depth"][0], s["depth"][1], None]
    r0 = relpose.relative_pose(s["rgb"][0], s["rgb"][2], D[0], None, K0=s["K"][0])
    assert r0 is None or not r0["reliable"]                         # what made this scene the case
    o = Reconstructor(num_threads=1)(list(s["rgb"]), K=[s["K"][0], s["K"][1], None], cam_to_world=[T[0], T[1], None], depth=D)
    assert 2 in o["pose_matches"]
    assert ev.relative_pose_errors(o["cam_to_world"], T, 1, 2)[0] < 2.0
    np.testing.assert_array_equal(o["cam_to_world"][:2], T[:2])     # the given poses stay
