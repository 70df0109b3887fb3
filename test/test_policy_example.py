"""magp_policy_example end to end: magp_node and the example node run as their own processes
(resolved as `ros2 run` does); two synthetic cameras are published from this process; the
example's PointStamped must carry the input set's stamp and a metric position of the object
under the requested pixel.

MAGP_TEST_WEIGHTS=PATH (or 'random') runs magp_node on other weights while developing (the
position check then fails for untrained weights).
"""
import os
import signal
import time

import cv2
import numpy as np
import pytest

import msg_adapters as ma
from magp_ros.training.synth import sample_views
from test_node_rig import NodeProcess, Rig, write_params

CAMERAS = ['head', 'wrist']
W, H = 160, 120
WEIGHTS = os.environ.get('MAGP_TEST_WEIGHTS', '')
SEED = 2_300_000_003   # a tabletop outside both the model's and the probe's seeds


def _target(scene):
    """The largest object in view 0, its most interior pixel (normalised) and true centre."""
    ids = scene['object_id'][0]
    counts = np.bincount(ids[ids >= 0].ravel())
    o = int(np.argmax(counts))
    dist = cv2.distanceTransform(np.pad(ids == o, 1).astype(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1]
    v, u = np.unravel_index(int(np.argmax(dist)), dist.shape)
    return [(u + 0.5) / W, (v + 0.5) / H], np.asarray(scene['objects'][o]['centre'])


@pytest.fixture(scope='module')
def scene():
    return sample_views(seed=SEED, n_views=2, width=W, height=H, kind='tabletop')


def test_example_publishes_metric_target_position(magp_executable, ros_env, tmp_path, scene):
    from geometry_msgs.msg import PointStamped

    uv, centre = _target(scene)
    params = write_params(tmp_path / 'params.yaml', CAMERAS, scene)
    args = ['--ros-args', '--params-file', params, '-p', 'num_threads:=1']
    if WEIGHTS:
        args += ['-p', f'weights:={WEIGHTS}']
    node = NodeProcess(magp_executable('magp_node'), args, ros_env, tmp_path / 'magp_node.log')
    example = NodeProcess(magp_executable('magp_policy_example'),
                          ['--ros-args', '-p', f'target_uv:=[{float(uv[0])!r}, {float(uv[1])!r}]'],
                          ros_env, tmp_path / 'magp_policy_example.log')
    rig = Rig(CAMERAS, scene)
    got = []
    rig.node.create_subscription(
        PointStamped, 'target_position',
        lambda m: got.append((ma.stamp_to_ns(m.header.stamp), m)), 10)
    try:
        rig.wait_connected(node)
        deadline = time.monotonic() + 60
        while len(got) < 3 and time.monotonic() < deadline:
            assert example.alive(), example.log()
            rig.stream(0.5)
        assert len(got) >= 3, f'no PointStamped on /target_position\n{example.log()}\n{node.log()[-3000:]}'
        tokens_stamps = {st for st, _, _ in rig.outputs('/magp/tokens')}
        for stamp, msg in got:
            # the stamp of a synchronised input set (first camera's), via the tokens
            assert stamp in rig.published['head'] and stamp in tokens_stamps
            assert msg.header.frame_id == 'world'
            p = np.array([msg.point.x, msg.point.y, msg.point.z])
            assert np.isfinite(p).all()
            # metric, in the world frame: near the clicked object's true centre (the probe
            # head's mean tabletop error is ~5 cm; 13 cm on this scene)
            err = np.linalg.norm(p - centre)
            assert err < 0.15, (p, centre, err)
        assert example.stop(signal.SIGINT) == 0
        assert 'Traceback' not in example.log(), example.log()
    finally:
        rig.close()
        example.stop(signal.SIGKILL)
        node.stop(signal.SIGKILL)
