"""magp_node end to end: the node runs as its own process (resolved as `ros2 run` does), two
synthetic cameras with known metric geometry are published from this process over DDS, and
every output is checked against the ground truth.

The node uses the shipped weights. MAGP_TEST_WEIGHTS=PATH (or 'random') points it at other
weights while developing; the metric checks without depth then fail for untrained weights.
"""

import os
import signal
import time

import numpy as np
import pytest

import msg_adapters as ma
from magp_ros.training.synth import sample_views
from test_node_rig import MS, Rig, cloud_xyz, start_node, surface_error

CAMERAS = ['head', 'wrist']
W, H = 160, 120


@pytest.fixture(scope='module')
def scene():
    return sample_views(seed=7, n_views=2, width=W, height=H, kind='tabletop')


@pytest.fixture(scope='module')
def node(magp_executable, ros_env, tmp_path_factory, scene):
    proc = start_node(magp_executable('magp_node'), ros_env, tmp_path_factory.mktemp('node'), CAMERAS, scene)
    yield proc
    proc.stop(signal.SIGKILL)


@pytest.fixture(scope='module')
def rig(node, scene):
    r = Rig(CAMERAS, scene)
    r.wait_connected(node)
    # Warm up: the first sets pay for lazy initialisation in the node.
    r.stream(1.0)
    yield r
    r.close()


def by_stamp(rig, topic, stamps):
    return {st: msg for st, msg, _ in rig.outputs(topic) if st in set(stamps)}


def test_outputs_carry_input_stamps_and_frames(rig, scene):
    stamps = rig.stream_until_outputs(3)
    head = set(stamps)
    wrist = {s + 2 * MS for s in stamps}  # the rig stamps the second camera 2 ms later
    for topic in rig.output_topics:
        # Nothing with a stamp that was not its camera's (or, fused, the first camera's).
        cam = topic.split('/')[1] if topic.split('/')[1] in CAMERAS else 'head'
        assert {st for st, _, _ in rig.outputs(topic)} <= rig.published[cam], topic
    for topic in ('/magp/points', '/magp/poses', '/magp/tokens'):
        for st, msg in by_stamp(rig, topic, stamps).items():
            assert msg.header.frame_id == 'world'
    points = set(by_stamp(rig, '/magp/points', stamps))
    for cam, own in (('head', head), ('wrist', wrist)):
        depths = by_stamp(rig, f'/{cam}/magp/depth', own)
        infos = by_stamp(rig, f'/{cam}/magp/camera_info', own)
        # Per-camera outputs carry their own image's stamp, for the same sets.
        shift = 0 if cam == 'head' else 2 * MS
        assert {st - shift for st in depths} >= points - {max(points)}
        for st, d in depths.items():
            assert (d.header.frame_id, d.encoding, d.width, d.height) == (
                f'{cam}_optical', '32FC1', W, H)
            assert infos[st].header.frame_id == f'{cam}_optical'
    tokens = ma.tokens_from_msg(next(iter(by_stamp(rig, '/magp/tokens', stamps).values())))
    assert tokens.shape[0] == 2 and tokens.shape[1] > 1 and np.isfinite(tokens).all()


def test_geometry_is_metric_with_depth_given(rig, scene):
    stamps = rig.stream_until_outputs(1)
    st = sorted(by_stamp(rig, '/magp/points', stamps))[-1]
    # Fused cloud, both cameras: error in metres against the true surface.
    pts = cloud_xyz(by_stamp(rig, '/magp/points', [st])[st])
    assert len(pts) > 0.95 * 2 * (W // 2) * (H // 2)  # cloud_stride 2 by default
    err = surface_error(pts, scene)
    assert np.median(err) < 0.002 and np.percentile(err, 95) < 0.01, np.percentile(
        err, [50, 95, 99])
    # Poses are the given extrinsics; camera infos the given intrinsics.
    poses = [ma.pose_to_matrix(p) for p in by_stamp(rig, '/magp/poses', [st])[st].poses]
    np.testing.assert_allclose(poses, scene['cam_to_world'], atol=1e-6)
    for i, cam in enumerate(CAMERAS):
        own = st + i * 2 * MS
        info = by_stamp(rig, f'/{cam}/magp/camera_info', [own])[own]
        K, w, h, _, _ = ma.camera_info_to_intrinsics(info)
        np.testing.assert_allclose(K, scene['K'][i], atol=1e-9)
        d = ma.depth_to_metres(by_stamp(rig, f'/{cam}/magp/depth', [own])[own])
        assert np.nanmedian(np.abs(d - scene['depth'][i])) < 0.001


def test_depth_withheld_for_one_camera_is_still_metric(rig, scene):
    rig.stream(1.5, replace={('wrist', 'depth'): None})  # depth stream stops: not waited for
    stamps = rig.stream_until_outputs(2, replace={('wrist', 'depth'): None})
    own = [s + 2 * MS for s in stamps]
    depths = by_stamp(rig, '/wrist/magp/depth', own)
    gt = scene['depth'][1]
    rel = []
    for d in depths.values():
        d = ma.depth_to_metres(d)
        ok = np.isfinite(d)
        assert ok.mean() > 0.99
        rel.append(np.median(np.abs(d[ok] - gt[ok]) / gt[ok]))
    # Metric from the other camera's depth carried in through the extrinsics and from features
    # triangulated across the rig (magp_ros.engine.rig.triangulate)
    # (measured 0.1 %; 15.3 % before, from the plane sweep alone)
    assert np.median(rel) < 0.05, rel
    head = by_stamp(rig, '/head/magp/depth', stamps)
    d = ma.depth_to_metres(next(iter(head.values())))
    assert np.nanmedian(np.abs(d - scene['depth'][0])) < 0.001  # still given
    diag = rig.diagnostics[-1][3]
    assert diag['missing wrist'] == 'depth' and diag['missing head'] == 'none'


def test_camera_going_silent_and_coming_back(rig, scene):
    rig.stream(1.5, cams=['head'])  # wrist silent: nothing can be synchronised
    t_silent = time.monotonic()
    silent = rig.stream(1.0, cams=['head'])
    time.sleep(0.5)
    assert rig.stamps_out('/magp/points', silent) == []
    diags = [d for t, _, _, d in rig.diagnostics if t > t_silent]
    assert diags and float(diags[-1]['input rate /wrist/image_raw (Hz)']) == 0.0
    # the rate of a report while the head streamed at 10 Hz (the last one may fall in the
    # half second of silence after the stream, and its window then holds half the frames)
    assert max(float(d['input rate /head/image_raw (Hz)']) for d in diags) > 5
    rig.stream_until_outputs(3)


def test_diagnostics(rig, scene):
    rig.stream(2.5)
    t, level, message, values = rig.diagnostics[-1]
    assert level == 0, message  # OK
    assert float(values['output rate (Hz)']) > 0.5
    assert 0 < float(values['latency p50 (ms)']) < 2000
    # stamp -> last image in: part of the latency, before the node could do anything
    assert 0 <= float(values['stage arrival p50 (ms)']) < float(values['latency p50 (ms)'])
    for cam in CAMERAS:
        for topic in ('image_raw', 'camera_info', 'depth/image_raw'):
            assert float(values[f'input rate /{cam}/{topic} (Hz)']) > 5
        assert values[f'scale reliable {cam}'] == 'true'      # depth given: metric
    assert int(values['sets published']) > 10


def test_sets_come_out_in_stamp_order_when_a_later_one_finishes_first(rig, node):
    # The test node runs two sets at once (one model thread on a machine with at least two
    # cores). A set without depth goes through the rig's feature matching; the set after it,
    # with depth, is done much sooner and must still be published after it.
    if (os.cpu_count() or 1) >= 2:
        assert '2 set(s) in flight' in node.log(), node.log()
    base = time.time_ns()
    stamps = []
    for i in range(8):
        st = base + i * 60 * MS
        kinds = ('camera_info', 'image') if i % 2 == 0 else ('camera_info', 'image', 'depth')
        rig.publish(st, kinds=kinds)
        stamps.append(st)
        time.sleep(0.02)
    rig.publish(base + 8 * 60 * MS)                    # completes the last set
    assert rig.wait_for(lambda: len(rig.stamps_out('/magp/poses', stamps)) >= 4, 60)
    time.sleep(1.0)                                    # anything still in flight
    for topic in ('/magp/poses', '/magp/points', '/head/magp/depth'):
        got = [st for st, _, _ in rig.outputs(topic) if st in set(stamps)]
        assert len(got) >= 4 and got == sorted(got), (topic, [(st - base) // MS for st in got])


def test_sigint_exits_cleanly(rig, node):
    assert node.alive()
    code = node.stop(signal.SIGINT)
    log = node.log()
    assert code == 0, log
    assert 'Traceback' not in log, log
