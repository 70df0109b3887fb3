"""Synthetic data: determinism, geometry conventions, multi-view consistency, sensor models."""

import numpy as np
import pytest

from magp_ros.training.synth import (KINDS, sample_rig, sample_scene, sample_views,
                            simulate_depth_sensor)

W, H = 96, 72


def _backproject(depth, K, T):
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    pix = np.stack([u, v, np.ones_like(u)], -1).astype(float)
    cam = (pix @ np.linalg.inv(K).T) * depth[..., None]
    return cam @ T[:3, :3].T + T[:3, 3]


def _project(pts, K, T):
    cam = (pts - T[:3, 3]) @ T[:3, :3]
    z = cam[..., 2]
    uv = cam @ K.T
    with np.errstate(divide='ignore', invalid='ignore'):
        return uv[..., 0] / z, uv[..., 1] / z, z


def test_deterministic_by_seed():
    a = sample_views(3, 3, W, H)
    b = sample_views(3, 3, W, H)
    for key in ('rgb', 'depth', 'K', 'cam_to_world', 'object_id', 'normal'):
        np.testing.assert_array_equal(a[key], b[key])
    assert (a['kind'], a['rig'], a['scale']) == (b['kind'], b['rig'], b['scale'])
    c = sample_views(4, 3, W, H)
    assert not np.array_equal(a['rgb'], c['rgb'])


@pytest.mark.parametrize('n_views', range(1, 9))
def test_shapes_dtypes_and_depth_for_any_view_count(n_views):
    s = sample_views(100 + n_views, n_views, 40, 30)
    V = n_views
    assert s['rgb'].shape == (V, 30, 40, 3) and s['rgb'].dtype == np.uint8
    assert s['depth'].shape == (V, 30, 40) and s['depth'].dtype == np.float32
    assert s['K'].shape == (V, 3, 3) and s['K'].dtype == np.float64
    assert s['cam_to_world'].shape == (V, 4, 4) and s['cam_to_world'].dtype == np.float64
    assert s['object_id'].shape == (V, 30, 40) and s['object_id'].dtype == np.int16
    assert np.all(np.isfinite(s['depth'])) and np.all(s['depth'] > 0)
    assert s['kind'] in KINDS and isinstance(s['rig'], str) and s['scale'] > 0
    assert s['object_id'].min() >= -1 and s['object_id'].max() < len(s['objects'])
    R = s['cam_to_world'][:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)


def test_intrinsics_ranges():
    for seed in range(10):
        rng = np.random.default_rng(seed)
        Ks, _, _ = sample_rig(rng, sample_scene(rng), 4, 128, 96)
        for K in Ks:
            hfov = 2 * np.degrees(np.arctan(64 / K[0, 0]))
            assert 45 - 1e-6 <= hfov <= 90 + 1e-6
            assert abs(K[1, 1] / K[0, 0] - 1) <= 0.03 + 1e-9
            assert abs(K[0, 2] - 63.5) <= 0.05 * 128 + 1e-9
            assert abs(K[1, 2] - 47.5) <= 0.05 * 96 + 1e-9


def _bilinear(img, u, v):
    """Bilinear samples of img (H,W[,C]) at float pixel coords, plus the 4 neighbours."""
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = (u - u0), (v - v0)
    n = [img[v0, u0], img[v0, u0 + 1], img[v0 + 1, u0], img[v0 + 1, u0 + 1]]
    if img.ndim == 3:
        a, b = a[:, None], b[:, None]
    val = (n[0] * (1 - a) + n[1] * a) * (1 - b) + (n[2] * (1 - a) + n[3] * a) * b
    return val, np.stack(n)


@pytest.mark.parametrize('kind', KINDS)
def test_views_agree_on_shared_surfaces(kind):
    """Back-project view 0, project into view 1: visible points match in depth and colour."""
    checked = 0
    for seed in range(6):
        s = sample_views(seed, 2, 128, 96, kind)
        pts = _backproject(s['depth'][0].astype(float), s['K'][0], s['cam_to_world'][0])
        u, v, z = _project(pts.reshape(-1, 3), s['K'][1], s['cam_to_world'][1])
        inside = (z > 0) & (u >= 0) & (u < 127) & (v >= 0) & (v < 95)
        u, v, z = u[inside], v[inside], z[inside]
        # 1/z is linear in the image across a plane, so interpolate that.
        inv, nb = _bilinear(1.0 / s['depth'][1].astype(float), u, v)
        d1 = 1.0 / inv
        smooth = nb.max(0) / nb.min(0) < 1.05  # skip pixels straddling a depth edge
        # Points behind view 1's surface are occluded there; a point in front of it would
        # contradict view 1's depth, which only a wrong pose, K or depth would give.
        visible = smooth & (z <= d1 * 1.01)
        if visible.sum() < 300:
            continue
        checked += 1
        rel = np.abs(z[visible] - d1[visible]) / d1[visible]
        assert np.median(rel) < 0.002
        assert np.mean(z[visible] < d1[visible] * 0.99) < 0.03
        same = rel < 0.003
        c0 = s['rgb'][0].reshape(-1, 3)[inside][visible][same].astype(float)
        c1, _ = _bilinear(s['rgb'][1].astype(float), u[visible][same], v[visible][same])
        diff = np.abs(c0 - c1)
        assert np.median(diff) <= 6
        # A wrong correspondence would give unrelated colours.
        assert np.mean(diff.max(axis=1) < 25) > 0.8
    assert checked >= 3


def test_object_pixels_lie_inside_their_objects():
    for seed in range(8):
        s = sample_views(seed, 2, 96, 72)
        for i in range(2):
            pts = _backproject(s['depth'][i].astype(float), s['K'][i], s['cam_to_world'][i])
            oid = s['object_id'][i]
            for j in np.unique(oid[oid >= 0]):
                o = s['objects'][j]
                p = pts[oid == j]
                tol = 1e-3 * s['scale'] + 1e-4
                assert np.all(np.abs(p - o['centre']) <= o['size'] / 2 + tol), o['name']


@pytest.mark.parametrize('kind,scale,objsize', [
    ('tabletop', (0.6, 1.5), (0.02, 0.3)), ('bin', (0.6, 1.2), (0.02, 0.3)),
    ('shelf', (0.6, 1.4), (0.02, 0.3)), ('room', (2.0, 10.0), (0.2, 2.0))])
def test_metric_scale_per_kind(kind, scale, objsize):
    for seed in range(5):
        rng = np.random.default_rng(seed)
        scene = sample_scene(rng, kind)
        assert scene.kind == kind and scale[0] <= scene.scale <= scale[1]
        assert len(scene.objects) >= 1
        for o in scene.objects:
            assert np.all(o['dims'] >= objsize[0] - 1e-9) and np.all(o['dims'] <= objsize[1] + 1e-9)
            assert np.all(o['centre'] > scene.room_lo) and np.all(o['centre'] < scene.room_hi)
        K, T, rig = sample_rig(rng, scene, 2, 64, 48)
        dist = np.linalg.norm(T[:, :3, 3] - scene.focus, axis=1)
        if kind == 'room':
            assert np.all(dist < 8.0)
        else:
            assert np.all((dist > 0.1) & (dist < 2.0))


def test_stereo_rig_is_rectified():
    found = 0
    for seed in range(40):
        s = sample_views(seed, 2, 64, 48, 'tabletop')
        if s['rig'] != 'stereo':
            continue
        found += 1
        (T0, T1), (K0, K1) = s['cam_to_world'], s['K']
        np.testing.assert_allclose(T0[:3, :3], T1[:3, :3], atol=1e-12)
        np.testing.assert_array_equal(K0, K1)
        off = T0[:3, :3].T @ (T1[:3, 3] - T0[:3, 3])  # baseline in camera-0 frame
        assert 0.05 <= off[0] <= 0.12
        assert np.abs(off[1:]).max() < 1e-9
        if found == 4:
            break
    assert found == 4


def test_bad_arguments_raise_value_error():
    with pytest.raises(ValueError, match='kind'):
        sample_views(0, 2, 32, 24, 'kitchen')
    with pytest.raises(ValueError, match='n_views'):
        sample_views(0, 9, 32, 24)
    with pytest.raises(ValueError, match='mode'):
        simulate_depth_sensor(np.ones((4, 4)), None, np.random.default_rng(0), 'magic')


def _plane_step(h=60, w=80, near=1.0, far=2.0):
    depth = np.full((h, w), far, np.float32)
    depth[:, : w // 2] = near
    rgb = np.full((h, w, 3), 180, np.uint8)
    return depth, rgb


def test_realistic_holes_on_far_side_of_edges():
    depth, rgb = _plane_step()
    normal = np.zeros(depth.shape + (3,), np.float32)
    normal[..., 2] = -1
    for seed in range(5):
        out = simulate_depth_sensor(depth, rgb, np.random.default_rng(seed), 'realistic',
                                    normal=normal)
        assert out.dtype == np.float32 and out.shape == depth.shape
        far_band = np.isnan(out[:, 40]).mean()
        near_band = np.isnan(out[:, 39]).mean()
        assert far_band > 0.6 and near_band < 0.2
        inner = np.isnan(out[:, 50:]).mean()  # away from the edge: blobs and speckle only
        assert inner < 0.3


def test_realistic_noise_grows_with_z_squared_and_range_limits():
    z = np.full((100, 100), 3.0, np.float32)
    rgb = np.full((100, 100, 3), 200, np.uint8)
    out = simulate_depth_sensor(z, rgb, np.random.default_rng(1), 'realistic')
    err = out[np.isfinite(out)] - 3.0
    assert 0.0015 * 9 * 0.8 <= err.std() <= 0.003 * 9 * 1.2
    z1 = np.full((100, 100), 1.0, np.float32)
    out1 = simulate_depth_sensor(z1, rgb, np.random.default_rng(1), 'realistic')
    assert np.nanstd(out1 - 1.0) < err.std() / 5
    for bad in (0.1, 9.0):
        out = simulate_depth_sensor(np.full((20, 20), bad, np.float32), rgb[:20, :20],
                                    np.random.default_rng(0), 'realistic')
        assert np.isnan(out).all()


def test_realistic_drops_dark_and_grazing_surfaces():
    z = np.full((50, 50), 1.0, np.float32)
    dark = np.zeros((50, 50, 3), np.uint8)
    assert np.isnan(simulate_depth_sensor(z, dark, np.random.default_rng(0), 'realistic')).all()
    normal = np.zeros((50, 50, 3), np.float32)
    normal[..., 0] = np.cos(np.radians(5))  # 85 deg from the view ray
    normal[..., 2] = -np.sin(np.radians(5))
    bright = np.full((50, 50, 3), 200, np.uint8)
    out = simulate_depth_sensor(z, bright, np.random.default_rng(0), 'realistic', normal=normal)
    assert np.isnan(out).all()


def test_sparse_density():
    s = sample_views(5, 1, 128, 96)
    for d in (0.01, 0.05, 0.2):
        out = simulate_depth_sensor(s['depth'][0], s['rgb'][0], np.random.default_rng(0),
                                    'sparse', density=d)
        ok = np.isfinite(out)
        assert abs(ok.mean() - d) < 0.3 * d + 0.002
        np.testing.assert_array_equal(out[ok], s['depth'][0][ok])
    fr = [np.isfinite(simulate_depth_sensor(s['depth'][0], None, np.random.default_rng(i),
                                            'sparse')).mean() for i in range(20)]
    assert 0.007 < min(fr) and max(fr) < 0.06 and np.std(fr) > 0.003


def test_features_mode_is_what_rig_triangulation_gives():
    """'features': a few hundred samples, only inside the region another camera sees, on
    textured pixels, mostly within a few % of the truth with some gross outliers."""
    from magp_ros.training.train import seen_by_others

    s = sample_views(7, 2, 128, 96, 'shelf')
    region = seen_by_others(s, 0, [1])
    assert 0.05 < region.mean() < 1.0
    grad = np.hypot(*np.gradient(s['rgb'][0].astype(float).mean(-1)))
    counts = []
    for seed in range(10):
        out = simulate_depth_sensor(s['depth'][0], s['rgb'][0], np.random.default_rng(seed), 'features',
                                    region=region)
        ok = np.isfinite(out)
        counts.append(ok.sum())
        assert region[ok].all()
        assert np.median(grad[ok]) > 2 * np.median(grad[region])
        rel = np.abs(np.log(out[ok] / s['depth'][0][ok]))
        assert np.median(rel) < 0.03 and np.mean(rel > 0.2) < 0.2
    assert 20 <= min(counts) and max(counts) <= 400 and np.std(counts) > 20


def test_seen_by_others_matches_projection():
    """The training region of 'features' depth: a stereo pair sees most of each other, and
    every pixel it marks lands on the other view's surface."""
    from magp_ros.training.train import seen_by_others

    s = sample_views(3, 2, W, H)
    m = seen_by_others(s, 0, [1])
    P = _backproject(s['depth'][0], s['K'][0], s['cam_to_world'][0])
    u, v, z = _project(P[m], s['K'][1], s['cam_to_world'][1])
    ui, vi = np.round(u).astype(int), np.round(v).astype(int)
    assert ((ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)).all()
    np.testing.assert_allclose(z, s['depth'][1][vi, ui], rtol=0.03)
    assert seen_by_others(s, 0, []).sum() == 0


def test_scanlines_and_dense():
    s = sample_views(6, 1, 128, 96, 'tabletop')
    d = s['depth'][0]
    out = simulate_depth_sensor(d, s['rgb'][0], np.random.default_rng(2), 'scanlines')
    rows = np.isfinite(out).any(axis=1)
    assert 8 <= rows.sum() <= 32
    assert np.isfinite(out[rows]).mean() > 0.25
    rel = np.abs(out - d)[np.isfinite(out)] / d[np.isfinite(out)]
    assert np.median(rel) < 0.01
    dense = simulate_depth_sensor(d, s['rgb'][0], np.random.default_rng(2), 'dense')
    assert np.isfinite(dense).all()
    assert np.median(np.abs(dense - d) / d) < 0.003


def test_views_of_a_sample_overlap():
    """Every view sees mostly what lies inside view 0's frustum (all look at one region)."""
    fr = []
    for seed in range(40):
        n = 2 + seed % 4
        s = sample_views(seed, n, 32, 24)
        for i in range(1, n):
            pts = _backproject(s['depth'][i].astype(float), s['K'][i], s['cam_to_world'][i])
            u, v, z = _project(pts, s['K'][0], s['cam_to_world'][0])
            fr.append(np.mean((z > 0) & (u >= -0.5) & (u < 31.5) & (v >= -0.5) & (v < 23.5)))
    fr = np.array(fr)
    assert np.median(fr) > 0.6
    assert np.mean(fr < 0.1) < 0.05


def test_cameras_stand_in_free_space():
    from magp_ros.training.synth.scenes import inside_any
    for seed in range(30):
        rng = np.random.default_rng(seed)
        scene = sample_scene(rng)
        K, T, rig = sample_rig(rng, scene, 1 + seed % 8, 32, 24)
        for eye in T[:, :3, 3]:
            assert np.all(eye > scene.room_lo) and np.all(eye < scene.room_hi)
            assert not inside_any(scene, eye), (seed, rig)


def test_normals_face_the_camera_and_render_matches_sample_views():
    from magp_ros.training.synth import render
    s = sample_views(11, 2, 64, 48)
    n = s['normal']
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-4)
    u, v = np.meshgrid(np.arange(64), np.arange(48))
    for i in range(2):
        ray = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(s['K'][i]).T
        assert np.mean(np.einsum('hwi,hwi->hw', n[i], ray) < 0) > 0.999
    # The lower-level calls give the same views.
    rng = np.random.default_rng(11)
    scene = sample_scene(rng)
    K, T, rig = sample_rig(rng, scene, 2, 64, 48)
    assert rig == s['rig']
    r = render(scene, K[1], T[1], 64, 48)
    np.testing.assert_array_equal(r['rgb'], s['rgb'][1])
    np.testing.assert_array_equal(r['depth'], s['depth'][1])


def test_rgb_noise_option():
    a = sample_views(2, 2, 64, 48)
    b = sample_views(2, 2, 64, 48, rgb_noise=3.0)
    c = sample_views(2, 2, 64, 48, rgb_noise=3.0)
    np.testing.assert_array_equal(b['rgb'], c['rgb'])
    np.testing.assert_array_equal(a['depth'], b['depth'])
    diff = b['rgb'].astype(float) - a['rgb']
    assert 2.0 < diff.std() < 4.0
