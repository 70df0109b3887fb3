"""MetricGrounding: identity at init, view masks, gradients; the probe head's plumbing."""
import math

import pytest
import torch

from magp_ros.policy import METRIC_CHANNELS, MetricGrounding
from magp_ros.probe_head import ProbeHead, fourier_uv, load_head, save_head, token_grid

torch.set_num_threads(1)


def _inputs(b=3, l=16, dp=64, v=2, t=13, dg=36, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, l, dp, generator=g), torch.randn(b, v, t, dg, generator=g)


def _trained(module, seed=1):
    """The module with all weights random (as after training), so outputs depend on inputs."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.2)
    return module


def test_fresh_module_is_exactly_the_identity():
    h, geo = _inputs()
    m = MetricGrounding(64, 36, heads=4)
    assert torch.equal(m(h, geo), h)
    assert torch.equal(m(h, geo.flatten(1, 2)), h)
    assert torch.equal(m(h, geo, torch.tensor([[True, False], [False, False], [True, True]])), h)


def test_masked_view_does_not_influence_output():
    h, geo = _inputs()
    m = _trained(MetricGrounding(64, 36, heads=4))
    mask = torch.tensor([[True, False], [True, True], [False, True]])
    out = m(h, geo, mask)
    changed = geo.clone()
    changed[0, 1] = 1e3 * torch.randn_like(changed[0, 1])   # masked in sample 0
    changed[2, 0] = float('nan')                              # masked in sample 2: NaN too
    out2 = m(h, changed, mask)
    assert torch.equal(out2[0], out[0])
    assert torch.equal(out2[2], out[2])
    # and an unmasked view does influence it
    changed[1, 1] += 1.0
    assert not torch.allclose(m(h, changed, mask)[1], out[1])


def test_mask_equals_dropping_the_view():
    h, geo = _inputs()
    m = _trained(MetricGrounding(64, 36, heads=4))
    mask = torch.tensor([[True, False]] * 3)
    assert torch.allclose(m(h, geo, mask), m(h, geo[:, :1]), atol=1e-5)


def test_single_sample_mask_and_memory_reuse():
    h, geo = _inputs(b=1)
    m = _trained(MetricGrounding(64, 36, heads=4))
    mask = torch.tensor([[False, True]])
    assert torch.allclose(m(h, geo, mask), m(h, geo[:, 1:]), atol=1e-5)
    mem = m.memory(geo, mask)
    for _ in range(2):   # projected once, used twice
        assert torch.equal(m(h, mem), m(h, geo, mask))
    h2, geo2 = _inputs(b=3)
    mask2 = torch.tensor([[True, False], [False, False], [True, True]])
    assert torch.equal(m(h2, m.memory(geo2, mask2)), m(h2, geo2, mask2))
    with pytest.raises(ValueError, match='batch'):
        m(h, m.memory(geo2, mask2))


def test_fully_masked_sample_gets_no_update_and_no_nan():
    h, geo = _inputs()
    m = _trained(MetricGrounding(64, 36, heads=4))
    mask = torch.tensor([[False, False], [True, True], [False, False]])
    h.requires_grad_(True)
    out = m(h, geo, mask)
    assert torch.isfinite(out).all()
    assert torch.equal(out[0], h[0]) and torch.equal(out[2], h[2])
    assert not torch.allclose(out[1], h[1])
    out.sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in m.parameters() if p.grad is not None)


def test_gradient_flows_from_identity_init():
    h, geo = _inputs()
    m = MetricGrounding(64, 36, heads=4)
    target = torch.randn_like(h)
    opt = torch.optim.SGD(m.parameters(), lr=0.1)
    loss = ((m(h, geo) - target) ** 2).mean()
    loss.backward()
    # zero-init output: only W_O moves first, then everything does
    assert m.to_out.weight.grad.abs().sum() > 0
    opt.step()
    opt.zero_grad()
    loss2 = ((m(h, geo) - target) ** 2).mean()
    loss2.backward()
    for name, p in m.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert loss2 < loss
    # and into the inputs (the policy and the geometry tokens can be trained through it)
    h2, geo2 = h.clone().requires_grad_(True), geo.clone().requires_grad_(True)
    m(h2, geo2).sum().backward()
    assert geo2.grad.abs().sum() > 0 and h2.grad.abs().sum() > 0


def test_metric_channels_pass_unnormalised():
    """The learned channels are layer-normed (their scale does not matter); the metric anchors
    are not (metres stay metres: scaling them changes the output)."""
    h, geo = _inputs()
    m = _trained(MetricGrounding(64, 36, heads=4))
    out = m(h, geo)
    scaled = geo.clone()
    scaled[..., :-METRIC_CHANNELS] *= 7.0
    assert torch.allclose(m(h, scaled), out, atol=1e-4)
    metres = geo.clone()
    metres[..., -METRIC_CHANNELS:] *= 7.0
    assert not torch.allclose(m(h, metres), out, atol=1e-3)


def test_bad_shapes_raise_value_error():
    h, geo = _inputs()
    m = MetricGrounding(64, 36, heads=4)
    with pytest.raises(ValueError, match='h_geo'):
        m(h, geo[..., :30])
    with pytest.raises(ValueError, match='view_mask'):
        m(h, geo, torch.ones(3, 5, dtype=torch.bool))
    with pytest.raises(ValueError, match='h_vl'):
        m(h[0], geo)
    with pytest.raises(ValueError, match='divisible'):
        MetricGrounding(60, 36, heads=8)


def test_token_grid_and_fourier():
    assert token_grid(109) == (9, 12)
    assert token_grid(1 + 12 * 16) == (12, 16)
    f = fourier_uv(torch.tensor([[0.25, 0.5]]), 3)
    assert f.shape == (1, 12)
    assert math.isclose(float(f[0, 0]), math.sin(0.25 * math.pi), abs_tol=1e-6)


def test_probe_head_runs_any_view_count_and_round_trips(tmp_path):
    head = _trained(ProbeHead(token_dim=20, dim=16, heads=2, n_queries=4, layers=1, n_freq=2)).eval()
    clicks = torch.rand(2, 2, 2)
    for v in (1, 2, 3):
        out = head(torch.randn(2, v, 1 + 3 * 4, 20), clicks, (3, 4))
        assert out['centre'].shape == (2, 3) and out['distance'].shape == (2,)
    tokens = torch.randn(2, 2, 13, 20)
    path = tmp_path / 'head.safetensors'
    save_head(head, str(path), dict(grid=[3, 4]))
    loaded, meta = load_head(str(path))
    assert meta['grid'] == [3, 4]
    assert torch.equal(loaded(tokens, clicks, (3, 4))['centre'], head(tokens, clicks, (3, 4))['centre'])
    with pytest.raises(ValueError, match='patch grid'):
        head(torch.randn(2, 2, 14, 20), clicks, (3, 4))
    # a file whose tensors do not fit its config: the error names the tensor
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file
    from magp_ros.weights import WeightsError

    state = load_file(str(path))
    name = next(iter(state))
    state[name] = torch.zeros(*state[name].shape, 2)
    with safe_open(str(path), framework='pt') as f:
        md = f.metadata()
    bad = tmp_path / 'bad.safetensors'
    save_file(state, str(bad), metadata=md)
    with pytest.raises(WeightsError, match=name):
        load_head(str(bad))


def test_probe_questions_click_on_their_objects_and_frames_agree():
    """The probe's questions: clicks land on the named objects' masks, training questions
    are drawn from the same pool, and (b)'s targets are camera 0's view of the world ones."""
    import numpy as np
    from magp_ros.training import probe

    found = 0
    for seed in range(probe.TEST_SEED0 + 500, probe.TEST_SEED0 + 520):
        s, rec = probe.render_scene(seed, 'tabletop', 96, 72)
        tg = probe.pick_targets(rec, min_frac=0.01)
        if tg is None:
            continue
        found += 1
        ids = rec['object_id0']
        for k, centre in ((0, tg['centre']), (1, tg['centre2'])):
            u, v = tg['clicks'][k] * [96, 72] - 0.5
            o = int(ids[int(round(v)), int(round(u))])
            assert o >= 0
            np.testing.assert_allclose(s['objects'][o]['centre'], centre)
            if k == 0:
                np.testing.assert_allclose(tg['size'], np.sort(s['objects'][o]['dims'])[::-1])
        assert np.isclose(tg['distance'], np.linalg.norm(tg['centre'] - tg['centre2']))
        item = {**rec, **tg, 'tok_a': np.zeros((2, 5, 8), np.float32), 'tok_b': np.zeros((2, 5, 8), np.float32)}
        d = probe.stack([item, item])
        a, b = probe.setting_data(d, 'a'), probe.setting_data(d, 'b')
        T0 = rec['cam_to_world'][0]
        np.testing.assert_allclose(a['centre'][0].numpy(), tg['centre'], atol=1e-5)
        back = T0[:3, :3] @ b['centre'][0].numpy() + T0[:3, 3]
        np.testing.assert_allclose(back, tg['centre'], atol=1e-4)
        gen = torch.Generator().manual_seed(0)
        clicks, q, cam_d = probe.sample_questions(a, torch.tensor([0, 1]), gen)
        for k in range(2):
            for c, centre in ((clicks[k, 0], q['centre'][k]), (clicks[k, 1], q['centre2'][k])):
                u, v = c.numpy() * [96, 72] - 0.5
                o = int(ids[int(round(v)), int(round(u))])
                np.testing.assert_allclose(s['objects'][o]['centre'], centre.numpy(), atol=1e-5)
        # the membership targets: each patch's covered fraction of the object (8x8-pixel patches)
        pool = probe.click_pool(rec, 0.01, grid=(9, 12))
        for o, frac in zip(pool['objects'], pool['member']):
            assert frac.shape == (9 * 12,) and frac.min() >= 0 and frac.max() <= 1 + 1e-6
            assert np.isclose(frac.sum() * 64, (ids == o).sum(), rtol=1e-4)
            patch = frac.reshape(9, 12)
            r, c = np.unravel_index(int(np.argmax(patch)), patch.shape)
            assert (ids[8 * r:8 * r + 8, 8 * c:8 * c + 8] == o).mean() == pytest.approx(patch[r, c])
        if found == 2:
            break
    assert found == 2


def test_mask_reference_measures_the_masked_anchors_extents():
    """The size-only reference row: the masked patches' anchors' extents along their principal
    axes, whatever the frame (here a 20 x 10 cm rectangle of anchors, rotated)."""
    import numpy as np
    from magp_ros.training import probe

    rows, cols, c = 4, 6, 12
    tok = np.zeros((1, 2, 1 + rows * cols, c), np.float32)
    uu, vv = np.meshgrid(np.linspace(0, 0.2, cols), np.linspace(0, 0.1, rows))
    pts = np.stack([uu.ravel(), vv.ravel(), np.zeros(rows * cols)], -1)
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    tok[0, 0, 1:, -4:-1] = pts @ R.T + [1.0, 2.0, 0.5]
    member = np.ones((1, 2, rows * cols), np.float32)
    test = dict(tok_a=tok, member=member, size=np.array([[0.2, 0.1, 0.0]]))
    r = probe.mask_extent_reference(test, np.array(['tabletop']))
    assert r['all']['size_cm'] == pytest.approx(0.0, abs=1e-3)
    assert r['all']['position_cm'] is None
    test['size'] = np.array([[0.23, 0.1, 0.03]])
    assert probe.mask_extent_reference(test, np.array(['room']))['room']['size_cm'] == pytest.approx(2.0, abs=1e-3)


def test_principal_extents_are_rigid_invariant():
    """The head's size cue: a 30 x 10 cm rectangle of points, uniformly weighted, has
    extents L / sqrt(12) along its axes, in any frame; weights restrict it to a part."""
    from magp_ros.probe_head import principal_extents

    u, v = torch.meshgrid(torch.linspace(0, 0.3, 31), torch.linspace(0, 0.1, 11), indexing='ij')
    pts = torch.stack([u.flatten(), v.flatten(), torch.zeros(u.numel())], -1)[None].double()
    w = torch.full((1, 1, pts.shape[1]), 1.0 / pts.shape[1], dtype=torch.float64)
    ext = principal_extents(w, pts)[0, 0]
    # discrete uniform samples: sqrt((n^2 - 1) / 12) * spacing
    assert torch.allclose(ext[1:], torch.tensor([0.01 * math.sqrt(120 / 12), 0.01 * math.sqrt(960 / 12)],
                                                dtype=torch.float64), atol=1e-6)
    a = 1.1
    R = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]], dtype=torch.float64)
    assert torch.allclose(principal_extents(w, pts @ R.T + 3.0), ext, atol=1e-6)
    half = (pts[0, :, 0] <= 0.15 + 1e-9).double()
    ext_half = principal_extents((half / half.sum())[None, None], pts)[0, 0]
    assert ext_half[2] < 0.6 * ext[2] and torch.isclose(ext_half[1], ext[1], atol=1e-6)
