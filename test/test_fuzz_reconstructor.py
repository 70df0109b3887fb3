"""Reconstructor under degenerate and adversarial inputs (property-based, hypothesis).

Random sets of 1-3 views mix good inputs with degenerate ones: zero, negative, NaN or singular
intrinsics, non-rigid or non-finite poses, all-NaN / negative / wrong-shape depth, 1x1 and
odd-sized images, mismatched views and lists of the wrong length. Each call either raises
ValueError whose message names the first offending view (or list) and what is wrong, or
returns a result that is finite, has the documented shapes, respects every given input and
whose points are the back-projection of its depth. Images too large to process are refused
before anything is allocated.

Uses the shipped weights at a small model input; deterministic (see test_fuzz_adapters).
"""

import collections
import os
import tracemalloc

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings, strategies as st

from magp_ros.engine import inputs
from magp_ros.engine import reconstructor as R

EXAMPLES = int(os.environ.get('MAGP_FUZZ_EXAMPLES', '200'))
# A call runs the network (tens of ms): a quarter of the adapters' count.
FUZZ = settings(max_examples=max(1, EXAMPLES // 4), derandomize=True, database=None,
                deadline=None, print_blob=False,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
CASES = collections.defaultdict(collections.Counter)
NAN, INF = float('nan'), float('inf')

_rec = None


def reconstructor():
    global _rec
    if _rec is None:
        torch.set_num_threads(1)
        _rec = R.Reconstructor(resolution=32, num_threads=1)
    return _rec


# ---- inputs, each with what the contract says about it --------------------------------------
# Every generator returns (value, problem): problem None for a valid input, else a word the
# ValueError must contain, or 'extreme' for valid but absurd values (either a finite result
# or a ValueError is right for those).

def rotation(rng):
    q = rng.normal(size=4)
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def make_K(kind, w, h, rng):
    f = rng.uniform(0.3, 3.0) * max(w, h)
    K = np.array([[f, 0, (w - 1) / 2], [0, f * rng.uniform(0.8, 1.2), (h - 1) / 2], [0, 0, 1]])
    if kind == 'good':
        return K, None
    if kind == 'list':
        return K.tolist(), None
    if kind == 'extreme':
        K[:2, :3] *= 1e6
        return K, 'extreme'
    bad = {'zero_f': (0, 0, 0.0), 'neg_f': (1, 1, -f), 'nan': (0, 2, NAN), 'inf': (1, 2, INF),
           'third_row': (2, 0, 0.5)}
    if kind in bad:
        r, c, v = bad[kind]
        K[r, c] = v
        return K, {'third_row': 'third row'}.get(kind, 'K is singular')
    if kind == 'singular':
        return np.zeros((3, 3)), 'K is singular'
    if kind == 'shape':
        return np.eye(3)[:2], 'K must be 3x3'
    if kind == 'text':
        return 'fx=500', 'not a numeric array'
    raise AssertionError(kind)


def make_pose(kind, rng, origin):
    T = np.eye(4)
    T[:3, :3] = rotation(rng)
    T[:3, 3] = origin + rng.uniform(-3, 3, 3)
    if kind == 'good':
        return T, None
    if kind == 'identity':
        T[:3, :3] = np.eye(3)
        return T, None
    if kind == 'extreme':
        T[:3, 3] = 1e30
        return T, 'extreme'
    if kind == 'singular':
        T[:3, :3] = 0.0
        return T, 'not a proper rotation'
    if kind == 'reflection':
        T[:3, 0] *= -1
        return T, 'not a proper rotation'
    if kind == 'scaled':
        T[:3, :3] *= 2
        return T, 'not a proper rotation'
    if kind == 'nan':
        T[1, 3] = NAN
        return T, 'non-finite'
    if kind == 'inf':
        T[0, 0] = -INF
        return T, 'non-finite'
    if kind == 'bottom_row':
        T[3, 0] = 1.0
        return T, 'bottom row'
    if kind == 'shape':
        return T[:3], 'must be 4x4'
    raise AssertionError(kind)


def make_depth(kind, h, w, rng):
    d = rng.uniform(0.3, 8.0, (h, w)).astype(np.float32)
    if kind == 'good':
        return d, None
    if kind == 'holes':
        d[rng.random((h, w)) < 0.5] = NAN
        return d, None
    if kind == 'sparse':
        return np.where(rng.random((h, w)) < 0.05, d, 0.0).astype(np.float32), None
    if kind == 'all_nan':
        return np.full((h, w), NAN, np.float32), None
    if kind == 'all_zero':
        return np.zeros((h, w), np.float32), None
    if kind == 'negative_inf':
        d[::2] = -d[::2]
        d[:, ::3] = INF
        return d, None
    if kind == 'float64':
        return d.astype(np.float64), None
    if kind == 'millimetres_uint16':  # wrong unit but a valid array: metres taken as given
        return (d * 1000).astype(np.uint16), 'extreme'
    if kind == 'extreme':
        return np.full((h, w), 1e30, np.float32), 'extreme'
    if kind == 'shape':
        return d[:, :-1] if w > 1 else d[:-1], 'does not match the image'
    if kind == 'ndim':
        return d[..., None], 'does not match the image'
    if kind == 'text':
        return 'far', 'not a numeric array'
    raise AssertionError(kind)


K_KINDS = ['none'] * 4 + ['good'] * 4 + ['list', 'extreme', 'zero_f', 'neg_f', 'nan', 'inf',
                                         'third_row', 'singular', 'shape', 'text']
POSE_KINDS = ['none'] * 4 + ['good'] * 4 + ['identity', 'extreme', 'singular',
                                            'reflection', 'scaled', 'nan', 'inf', 'bottom_row',
                                            'shape']
DEPTH_KINDS = ['none'] * 4 + ['good', 'good', 'holes', 'sparse', 'all_nan', 'all_zero',
                              'negative_inf', 'float64', 'millimetres_uint16', 'extreme', 'shape',
                              'ndim', 'text']
SIZES = [(1, 1), (1, 7), (5, 1), (3, 4), (12, 16), (24, 32), (17, 33), (2, 200)]
# Valid (or valid but absurd) inputs: half the sets use only these, so that the success path
# is exercised as often as the refusals.
VALID = {'none', 'good', 'list', 'extreme', 'identity', 'holes', 'sparse', 'all_nan', 'all_zero',
         'negative_inf', 'float64', 'millimetres_uint16'}


@st.composite
def view_sets(draw):
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    v = draw(st.integers(1, 3))
    h, w = draw(st.sampled_from(SIZES))
    valid_only = draw(st.booleans())

    def kinds_of(kinds):
        return [k for k in kinds if k in VALID] if valid_only else kinds

    images, expected = [], []  # expected: (stage, view or None, problem word)
    for i in range(v):
        kind = draw(st.sampled_from(['good'] if valid_only else
                                    ['good'] * 12 + ['size', 'float', 'gray', 'rgba', 'empty']))
        if kind == 'good':
            images.append(rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
            continue
        if kind == 'size':
            im = np.zeros((h + 1, w, 3), np.uint8)
            problem = 'differs from view 0' if i > 0 else None
        elif kind == 'empty':
            im, problem = np.zeros((0, w, 3), np.uint8), 'at least 1x1'
        else:
            im = {'float': np.zeros((h, w, 3)), 'gray': np.zeros((h, w), np.uint8),
                  'rgba': np.zeros((h, w, 4), np.uint8)}[kind]
            problem = 'uint8 RGB'
        if i == 0 and kind == 'size':
            h += 1  # view 0 sets the size the others must have
        images.append(im)
        if problem:
            expected.append(('image', i, problem))

    def per_view(kinds, make, name):
        shape = draw(st.sampled_from(['list'] * 8 + ['none'] + (
            [] if valid_only else ['short', 'long', 'scalar'])))
        if shape == 'none':
            return None, []
        if shape == 'scalar':
            return 7, [(name, None, f'{name}: expected None or a list')]
        out, problems = [], []
        for i in range(v):
            kind = draw(st.sampled_from(kinds_of(kinds)))
            if kind == 'none':
                out.append(None)
                continue
            value, problem = make(kind, i)
            out.append(value)
            if problem:
                problems.append((name, i, problem))
        if shape == 'short':
            return out[:-1], [(name, None, f'{name}: got {v - 1} entries for {v} views')]
        if shape == 'long':
            return out + [None], [(name, None, f'{name}: got {v + 1} entries for {v} views')]
        return out, problems

    K, k_problems = per_view(K_KINDS, lambda kind, i: make_K(kind, w, h, rng), 'K')
    # a world frame far from the cameras (ECEF-like coordinates) for some sets
    origin = draw(st.sampled_from([0.0, 0.0, 6.4e6]))
    T, t_problems = per_view(POSE_KINDS, lambda kind, i: make_pose(kind, rng, origin),
                             'cam_to_world')
    D, d_problems = per_view(DEPTH_KINDS, lambda kind, i: make_depth(kind, h, w, rng), 'depth')
    return images, K, T, D, expected + k_problems + t_problems + d_problems


def first_error(problems):
    """The problem validation meets first: images, then K, cam_to_world, depth; in each, a
    wrong list length before any entry, entries in view order."""
    order = {'image': 0, 'K': 1, 'cam_to_world': 2, 'depth': 3}
    errors = [p for p in problems if p[2] != 'extreme']
    if not errors:
        return None
    img = [p for p in errors if p[0] == 'image']
    if img:  # every image is checked, then the sizes compared
        per_image = [p for p in img if p[2] != 'differs from view 0']
        return min(per_image or img, key=lambda p: p[1])
    return min(errors, key=lambda p: (order[p[0]], -1 if p[1] is None else p[1]))


def check_result(out, images, K, T, D, v, h, w):
    rec = reconstructor()
    assert out['depth'].shape == (v, h, w) and out['depth'].dtype == np.float32
    assert out['confidence'].shape == (v, h, w)
    assert out['K'].shape == (v, 3, 3) and out['cam_to_world'].shape == (v, 4, 4)
    assert out['points'].shape == (v, h, w, 3) and out['points'].dtype == np.float32
    wm, hm = rec.model_size(w / h)
    p = rec.cfg.patch
    assert out['tokens'].shape[:2] == (v, 1 + (wm // p) * (hm // p))
    assert out['tokens'].shape[2] == rec.token_dim and out['tokens'].dtype == np.float32
    for key in ('depth', 'confidence', 'K', 'cam_to_world', 'points', 'tokens'):
        assert np.isfinite(out[key]).all(), key
    assert (out['depth'] > 0).all()
    for i in range(v):
        k = None if K is None else K[i]
        t = None if T is None else T[i]
        d = None if D is None else D[i]
        assert out['given']['K'][i] == (k is not None)
        assert out['given']['pose'][i] == (t is not None)
        if k is not None:
            assert np.array_equal(out['K'][i], np.asarray(k, np.float64))
        if t is not None:
            assert np.array_equal(out['cam_to_world'][i], t)
        if d is not None:
            with np.errstate(over='ignore', invalid='ignore'):
                d = np.asarray(d, np.float32)
                valid = np.isfinite(d) & (d > 0)
            assert out['given']['depth'][i] == valid.any()
            assert np.array_equal(out['depth'][i][valid], d[valid])
        else:
            assert not out['given']['depth'][i]
        # points are the depth back-projected with the returned K and pose
        Ko, To = out['K'][i], out['cam_to_world'][i]
        cam = (out['points'][i].reshape(-1, 3).astype(np.float64) - To[:3, 3]) @ To[:3, :3]
        z = out['depth'][i].reshape(-1).astype(np.float64)
        scale = 1e-4 * (np.abs(To[:3, 3]).max() + z.max())
        np.testing.assert_allclose(cam[:, 2], z, rtol=1e-4, atol=scale)
        vv, uu = np.divmod(np.arange(h * w), w)
        np.testing.assert_allclose(cam[:, 0], (uu - Ko[0, 2]) / Ko[0, 0] * z, rtol=1e-3,
                                   atol=scale * (1 + abs(Ko[0, 2]) / Ko[0, 0]))


@FUZZ
@given(view_sets())
def prop_reconstructor(case):
    images, K, T, D, problems = case
    v = len(images)
    h, w = images[0].shape[:2]
    expected = first_error(problems)
    extreme = any(p[2] == 'extreme' for p in problems)
    try:
        out = reconstructor()(images, K=K, cam_to_world=T, depth=D)
    except ValueError as exc:
        msg = str(exc)
        if expected is None:
            # Only valid-but-absurd inputs may be refused, by the finiteness check.
            assert extreme and 'computed is not finite' in msg, msg
            CASES['reconstructor']['refused (non-finite result)'] += 1
            return
        _, view, word = expected
        assert word in msg, (expected, msg)
        if view is not None:
            assert msg.startswith(f'view {view}:'), (expected, msg)
        CASES['reconstructor']['refused'] += 1
        return
    assert expected is None, f'accepted, expected a ValueError about {expected}'
    check_result(out, images, K, T, D, v, h, w)
    CASES['reconstructor']['returned'] += 1


def test_reconstructor_bad_inputs_refused_or_answered():
    CASES.pop('reconstructor', None)
    prop_reconstructor()
    got = CASES['reconstructor']
    need = max(1, FUZZ.max_examples // 20)
    assert got['returned'] >= need and got['refused'] >= need, dict(got)


@st.composite
def huge_shapes(draw):
    h = draw(st.integers(1, 1 << 22))
    w = draw(st.integers(inputs.MAX_PIXELS // h + 1, inputs.MAX_PIXELS // h + 1000))
    return h, w


@settings(FUZZ, max_examples=max(1, EXAMPLES // 10))
@given(huge_shapes(), st.integers(1, 3))
def prop_huge_images(shape, v):
    """Views over MAX_PIXELS are zero-copy broadcasts here (no memory behind them): the
    refusal must come before the Reconstructor allocates anything of that size."""
    h, w = shape
    assert h * w > inputs.MAX_PIXELS
    good = np.zeros((24, 32, 3), np.uint8)
    huge = np.broadcast_to(np.zeros((1, 1, 3), np.uint8), (h, w, 3))
    views = [good] * (v - 1) + [huge]
    tracemalloc.start()
    try:
        try:
            reconstructor()(views)
            raised = None
        except ValueError as exc:
            raised = str(exc)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 << 20, f'{peak} bytes traced for a {w}x{h} view'
    assert raised and raised.startswith(f'view {v - 1}:') and 'pixels' in raised, raised
    CASES['huge_images']['refused'] += 1


def test_huge_images_refused_before_allocation():
    CASES.pop('huge_images', None)
    reconstructor()  # loading the weights is not part of the traced call
    prop_huge_images()
    assert CASES['huge_images']['refused'] >= 1, dict(CASES['huge_images'])


# ---- regressions: what fuzzing found (each raised another exception type before) -------------

@pytest.mark.parametrize('kwargs, message', [
    (dict(images=[np.zeros((0, 0, 3), np.uint8)]), 'view 0: image is 0x0'),  # ZeroDivisionError
    (dict(K=[{'fx': 1}, None]), 'view 0: K is not a numeric array'),            # TypeError
    (dict(K=5), 'K: expected None or a list of 2 entries'),                     # TypeError
    (dict(depth=[None, object()]), 'view 1: depth is not a numeric array'),     # TypeError
    (dict(images=3), 'images: expected a list'),                                # TypeError
    # accepted before, with a wrong result: not a pinhole K / not a rigid transform
    (dict(K=[np.array([[30, 0, 16], [0, 30, 12], [1, 1, 1.]]), None]), 'view 0: K third row'),
    (dict(cam_to_world=[None, np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0],
                                        [1, 1, 1, 5.]])]), 'view 1: cam_to_world bottom row'),
])
def test_regressions(kwargs, message):
    images = kwargs.pop('images', [np.zeros((24, 32, 3), np.uint8)] * 2)
    with pytest.raises(ValueError) as exc:
        reconstructor()(images, **kwargs)
    assert str(exc.value).startswith(message), str(exc.value)


def test_non_finite_results_are_refused_not_returned():
    out = {k: np.zeros((2, 3)) for k in ('depth', 'confidence', 'K', 'cam_to_world', 'points',
                                         'tokens')}
    assert inputs.check_finite(out) is out
    out['points'][1, 2] = np.inf
    with pytest.raises(ValueError, match=r'^view 1: the points computed is not finite'):
        inputs.check_finite(out)
