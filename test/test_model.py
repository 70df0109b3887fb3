"""MAGP building blocks against their straightforward definitions."""
import pytest
import torch
import torch.nn.functional as F

from magp_ros.model import MAGPConfig, PlaneSweep


def box_reference(x, k):
    """The k x k replicate-padded box mean PlaneSweep.box stands for (its former code)."""
    return F.avg_pool2d(F.pad(x, (k // 2,) * 4, mode="replicate"), k, 1)


@pytest.mark.parametrize("k", [5, 3, 1, 2, 4, 7])
@pytest.mark.parametrize("shape", [(40, 1, 36, 48), (3, 2, 9, 11), (2, 1, 1, 1), (1, 1, 1, 13), (1, 1, 8, 1), (1, 1, 2, 3)])
def test_separable_box_equals_the_2d_avg_pool(k, shape):
    gen = torch.Generator().manual_seed(k * 100 + sum(shape))
    ps = PlaneSweep(MAGPConfig(), window=k)
    for x in (torch.rand(shape, generator=gen),
              torch.randn(shape, generator=gen) * 50 + 100,        # large offset: rounding
              torch.rand(shape, generator=gen) ** 2 * 1e-3):
        got, ref = ps.box(x), box_reference(x, k)
        assert got.shape == ref.shape and got.dtype == ref.dtype
        torch.testing.assert_close(got, ref, rtol=2e-6, atol=1e-6 * float(x.abs().max()))


def test_box_of_a_validity_mask_is_exact():
    # the sweep keeps a pixel only where box(ok) > 0.999, i.e. its whole window is valid
    gen = torch.Generator().manual_seed(0)
    ps = PlaneSweep(MAGPConfig())
    for p in (0.001, 0.05, 0.5):
        ok = (torch.rand(40, 1, 72, 96, generator=gen) > p).float()
        assert torch.equal(ps.box(ok) > 0.999, box_reference(ok, 5) > 0.999)
        full = torch.ones(3, 1, 10, 12)
        assert torch.equal(ps.box(full), full)


def test_box_gradient_equals_the_2d_avg_pool():
    x = torch.rand(4, 1, 10, 12, requires_grad=True)
    ps = PlaneSweep(MAGPConfig())
    w = torch.rand(4, 1, 10, 12)
    (g,) = torch.autograd.grad((ps.box(x) * w).sum(), x)
    (g_ref,) = torch.autograd.grad((box_reference(x, 5) * w).sum(), x)
    torch.testing.assert_close(g, g_ref, rtol=1e-5, atol=1e-6)


def test_backproject_equals_the_pinhole_definition():
    import numpy as np
    from magp_ros.reconstructor import backproject
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    T = np.eye(4)
    T[:3, :3] = q * np.sign(np.linalg.det(q))
    T[:3, 3] = (0.4, -2.0, 1.5)
    K = np.array([[310.0, 0, 161.3], [0, 305.0, 118.9], [0, 0, 1]])
    for depth in (rng.uniform(0.3, 8.0, (120, 160)).astype(np.float32),
                  rng.uniform(0.3, 8.0, (240, 320)).astype(np.float32)[::2, ::3]):   # a strided view
        depth[5, 7] = np.nan
        h, w = depth.shape
        v, u = np.mgrid[0:h, 0:w]
        rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T          # (H,W,3) camera
        ref = (rays * depth[..., None].astype(np.float64)) @ T[:3, :3].T + T[:3, 3]
        got = backproject(depth, K, T)
        assert got.shape == (h, w, 3) and got.dtype == np.float32
        assert np.isnan(got[5, 7]).all()
        np.testing.assert_allclose(got, ref, rtol=2e-6, atol=2e-6 * np.nanmax(np.abs(ref)))
