"""The depth prior the network corrects: exact where the geometry allows it, never invented
where nothing was measured."""
import numpy as np

from magp_ros.fill import SPARSE_FRACTION, depth_prior


def _plane_depth(h=60, w=80, fx=70.0):
    # a slanted plane n.X = 1 seen by a pinhole camera: 1/z is linear in (u, v)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x, y = (u - w / 2) / fx, (v - h / 2) / fx
    n = np.array([0.2, -0.3, 0.6])
    return (1.0 / (n[0] * x + n[1] * y + n[2])).astype(np.float32)


def test_sparse_samples_of_a_plane_are_filled_exactly_inside_their_hull():
    gt = _plane_depth()
    rng = np.random.default_rng(0)
    d = np.where(rng.random(gt.shape) < 0.03, gt, np.nan)
    d[[0, 0, -1, -1], [0, -1, 0, -1]] = gt[[0, 0, -1, -1], [0, -1, 0, -1]]   # hull = the image
    prior, dist = depth_prior(d)
    np.testing.assert_allclose(prior, gt, rtol=1e-4)
    assert dist[np.isfinite(d)].max() == 0 and dist.max() > 1


def test_sparse_fill_beats_nearest_neighbour_on_a_plane():
    from magp_ros.eval import nn_fill

    gt = _plane_depth()
    d = np.where(np.random.default_rng(1).random(gt.shape) < 0.02, gt, np.nan)
    prior, _ = depth_prior(d)
    err = np.abs(prior - gt).mean()
    assert err < 0.25 * np.abs(nn_fill(d) - gt).mean()


def test_dense_input_with_holes_takes_the_nearest_measurement():
    gt = _plane_depth()
    d = gt.copy()
    d[20:30, 30:40] = np.nan                       # > SPARSE_FRACTION measured: NN fill
    assert np.isfinite(d).mean() > SPARSE_FRACTION
    prior, dist = depth_prior(d)
    assert np.array_equal(prior[np.isfinite(d)], gt[np.isfinite(d)])
    assert prior[25, 30] == gt[25, 29] and dist[25, 30] == 1


def test_measured_values_pass_through_and_nothing_measured_gives_none():
    gt = _plane_depth()
    d = np.where(np.random.default_rng(2).random(gt.shape) < 0.05, gt, 0.0)
    prior, _ = depth_prior(d)
    assert np.array_equal(prior[d > 0], gt[d > 0])
    assert depth_prior(np.full((4, 5), np.nan)) == (None, None)
    one_line = np.full((10, 10), np.nan, np.float32)
    one_line[5] = 2.0                              # collinear samples: no triangles, NN fill
    assert np.all(depth_prior(one_line)[0] == 2.0)


def test_a_hole_on_the_far_side_of_an_edge_takes_the_background():
    # a box at 1 m in front of a wall at 3 m; the sensor loses 2 px on the wall beside it
    d = np.full((40, 60), 3.0, np.float32)
    d[10:30, 10:30] = 1.0
    gt = d.copy()
    d[10:30, 30:32] = np.nan
    prior, _ = depth_prior(d)
    assert np.all(prior[10:30, 30:32] == 3.0)
    # nearest neighbour would have put half of that band on the box
    from magp_ros.eval import nn_fill
    assert np.any(nn_fill(d)[10:30, 30:32] == 1.0)
    assert np.array_equal(prior[np.isfinite(d)], gt[np.isfinite(d)])
