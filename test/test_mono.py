"""magp_ros.engine.mono: the monocular shape prior, its weights, its trainer and where the Reconstructor
uses it. Checked against the synthetic ground truth on scenes outside every training range."""

import json

import numpy as np
import pytest
import torch

from magp_ros.training import eval as ev
from magp_ros.engine import mono
from magp_ros.engine.reconstructor import Reconstructor
from magp_ros.weights import WeightsError, save_state


def _aligned_d125(d, gt):
    return ev.depth_metrics(d * ev.median_align(d, gt), gt)["d1.25"]


def test_shipped_prior_loads_and_reads_shape_better_than_a_constant():
    """Per-image median aligned, as magp_eval scores images alone: the prior's depth beats a
    constant (the same alignment of a flat map) on held-out views of every scene kind."""
    net = mono.load_mono()
    assert net is not None, "magp_ros/weights/mono.safetensors is missing"
    ours, flat = [], []
    for i in range(40):
        s = ev.heldout_scene(i)
        rel = mono.relative_depth(net, list(s["rgb"]))
        assert rel.shape == s["depth"].shape and rel.dtype == np.float32
        np.testing.assert_allclose(np.median(rel.reshape(len(rel), -1), 1), 1.0, rtol=0.02)
        for v in range(len(rel)):
            ours.append(_aligned_d125(rel[v], s["depth"][v]))
            flat.append(_aligned_d125(np.ones_like(rel[v]), s["depth"][v]))
    assert np.mean(ours) > np.mean(flat) + 0.03, (np.mean(ours), np.mean(flat))


def test_an_image_larger_than_the_prior_reads_like_its_training_renders():
    """The prior is trained on renders at its own size, one ray per pixel; a larger image is
    brought to that size so that it reads the same view as well as such a render of it
    (area averaging made it smoother than anything trained on: 0.044 of aligned delta lower
    on 120 validation scenes)."""
    net = mono.load_mono()
    w, h = mono.model_size(net.cfg, 4 / 3)
    big, small = [], []
    for i in range(20):
        for (W, H), acc in (((320, 240), big), ((w, h), small)):
            s = ev.heldout_scene(i, width=W, height=H)
            rel = mono.relative_depth(net, list(s["rgb"]))
            acc += [_aligned_d125(rel[v], s["depth"][v]) for v in range(len(rel))]
    assert abs(np.mean(big) - np.mean(small)) < 0.01, (np.mean(big), np.mean(small))


def test_weights_that_do_not_fit_are_refused(tmp_path):
    small = mono.MonoDepth(mono.MonoConfig(widths=(8, 16)))
    path = str(tmp_path / "m.safetensors")
    save_state(small, path)
    assert mono.load_mono(path).cfg.widths == (8, 16)           # its own config: loads
    from safetensors.torch import save_file

    sd = {k: v.contiguous() for k, v in small.state_dict().items()}
    sd["out.weight"] = torch.zeros(1, 8, 5, 5)
    save_file(sd, path, metadata={"config": json.dumps(small.cfg.to_dict())})
    with pytest.raises(WeightsError, match="out.weight"):
        mono.load_mono(path)
    with pytest.raises(WeightsError, match="not found"):
        mono.load_mono(str(tmp_path / "absent.safetensors"))
    # the transformer's weights given as the prior: named as the wrong model's file
    from magp_ros.weights import DEFAULT_WEIGHTS
    with pytest.raises(WeightsError, match="unusable for a monocular prior .*another model's weights file"):
        mono.load_mono(DEFAULT_WEIGHTS)


def test_training_resumes_where_it_stopped(tmp_path):
    """A run stopped at step 2 and resumed to 4 ends with the weights of a run straight to 4
    (each step's scenes are fixed by its number)."""
    from magp_ros.training.train_mono import train

    torch.set_num_threads(1)
    cfg = mono.MonoConfig(widths=(8, 16, 16), width=64)
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    assert train(a, 4, 1, 1e-3, cfg, budget_min=None, every=2) == 4
    # the same schedule (4 steps), stopped after its first step by a zero budget, then resumed
    train(b, 4, 1, 1e-3, cfg, budget_min=0.0, every=2)
    assert train(b, 4, 1, 1e-3, cfg, resume=str(tmp_path / "b" / "last.pt"), every=2) == 4
    wa = torch.load(str(tmp_path / "a" / "last.pt"), weights_only=True)["model"]
    wb = torch.load(str(tmp_path / "b" / "last.pt"), weights_only=True)["model"]
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=1e-4, atol=1e-5)
    lines = [json.loads(x) for x in open(str(tmp_path / "a" / "log.jsonl"))]
    assert lines[-1]["step"] == 4 and np.isfinite(lines[-1]["loss"])


def test_views_without_any_depth_take_the_prior_shape_at_the_networks_scale():
    """One view, image only: nothing is triangulated, so the output is the prior's shape at
    the median of the network's own depth (its guess of the unit)."""
    s = ev.heldout_scene(5)
    with_prior, without = Reconstructor(num_threads=1), Reconstructor(num_threads=1, mono=False)
    o = with_prior([s["rgb"][0]])["depth"][0]
    net = without([s["rgb"][0]])["depth"][0]
    rel = mono.relative_depth(with_prior.mono, [s["rgb"][0]])[0]
    r = o / rel
    assert r.std() / r.mean() < 1e-5
    # (the prior's median is set at its own resolution, before upsampling)
    assert abs(np.median(o) / np.median(net) - 1) < 1e-3
    # given depth is never replaced
    d = s["depth"][0].copy()
    d[:40] = np.nan
    o = with_prior([s["rgb"][0]], depth=[d])["depth"][0]
    np.testing.assert_array_equal(o[40:], d[40:])
