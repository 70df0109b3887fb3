"""magp_node survives bad input: malformed messages and stamps jumping back are logged with
the topic and the problem, and the node keeps publishing. Run in a namespace (``__ns``) to
check that every topic is relative. Ends with SIGTERM: exit code 0, no traceback.
"""

import copy
import signal
import time

import numpy as np
import pytest

import msg_adapters as ma
from magp_ros.training.synth import sample_views
from test_node_rig import Rig, start_node

CAMERAS = ['left', 'right']
NS = '/robot'
W, H = 160, 120


@pytest.fixture(scope='module')
def scene():
    return sample_views(seed=3, n_views=2, width=W, height=H, kind='bin')


@pytest.fixture(scope='module')
def node(magp_executable, ros_env, tmp_path_factory, scene):
    proc = start_node(magp_executable('magp_node'), ros_env, tmp_path_factory.mktemp('node_robust'),
                      CAMERAS, scene, '-r', f'__ns:={NS}')
    yield proc
    proc.stop(signal.SIGKILL)


@pytest.fixture(scope='module')
def rig(node, scene):
    r = Rig(CAMERAS, scene, ns=NS)
    r.wait_connected(node)
    r.stream_until_outputs(1)
    yield r
    r.close()


def bad(rig, cam, kind, **fields):
    msg = copy.deepcopy(rig.messages[cam, kind])
    for name, value in fields.items():
        setattr(msg, name, value)
    return msg


def survives(rig, node, replace, warning, seconds=1.5):
    """Send frames with ``replace`` for a while, then good ones: outputs resume and the
    log has ``warning``."""
    rig.stream(seconds, replace=replace)
    rig.stream_until_outputs(2)
    assert node.alive()
    assert rig.wait_for(lambda: warning in node.log(), 5.0), node.log()
    return node.log()


def test_wrong_encoding(rig, node):
    msg = bad(rig, 'right', 'image', encoding='yuv444_weird')
    log = survives(rig, node, {('right', 'image'): msg}, f'{NS}/right/image_raw: ')
    assert 'yuv444_weird' in log


def test_wrong_data_length(rig, node):
    img = rig.messages['left', 'image']
    msg = bad(rig, 'left', 'image', data=img.data[:len(img.data) - 100])
    survives(rig, node, {('left', 'image'): msg}, f'{NS}/left/image_raw: Image.')


def test_zero_intrinsics_are_treated_as_missing(rig, node, scene):
    msg = bad(rig, 'left', 'camera_info', k=np.zeros(9))
    t0 = time.monotonic()
    rig.stream(1.0, replace={('left', 'camera_info'): msg})
    stamps = rig.stream_until_outputs(2, replace={('left', 'camera_info'): msg})
    assert rig.wait_for(lambda: f'{NS}/left/camera_info: ' in node.log(), 5.0), node.log()
    infos = [m for st, m, t in rig.outputs(f'{NS}/left/magp/camera_info', since=t0)
             if st in set(stamps)]
    K, _, _, _, _ = ma.camera_info_to_intrinsics(infos[-1])  # valid: predicted
    assert not np.allclose(K, scene['K'][0])
    # The right camera's given intrinsics are still used.
    right = [m for st, m, t in rig.outputs(f'{NS}/right/magp/camera_info', since=t0)]
    np.testing.assert_allclose(ma.camera_info_to_intrinsics(right[-1])[0], scene['K'][1],
                               atol=1e-9)


def test_nan_and_inf_depth(rig, node):
    d = np.full((H, W), np.nan, np.float32)
    d[:10] = np.inf
    msg = ma.numpy_to_image(d, '32FC1', ma.make_header(0, 'right_optical'))
    survives(rig, node, {('right', 'depth'): msg},
             f'{NS}/right/depth/image_raw: no valid depth pixels')


def test_depth_not_registered_to_the_image(rig, node):
    d = np.ones((H, W // 2), np.float32)
    msg = ma.numpy_to_image(d, '32FC1', ma.make_header(0, 'left_optical'))
    survives(rig, node, {('left', 'depth'): msg}, f'{NS}/left/depth/image_raw: depth is ')


def test_camera_info_of_another_size(rig, node, scene):
    K = scene['K'][1].copy()
    K[:2] *= 2
    msg = ma.intrinsics_to_camera_info(K, 2 * W, 2 * H, header=ma.make_header(0, 'right_optical'))
    survives(rig, node, {('right', 'camera_info'): msg},
             f'{NS}/right/camera_info: CameraInfo describes a {2 * W} x {2 * H} image')


def test_stamps_jumping_back(rig, node):
    # A bag loop: time goes back a minute and runs on from there.
    back = time.time_ns() - 60 * 1_000_000_000
    stamps = []
    for k in range(300):
        st = back + k * 100_000_000
        rig.publish(st)
        stamps.append(st)
        time.sleep(0.1)
        if min(rig.counts(stamps).values()) >= 2:
            break
    assert min(rig.counts(stamps).values()) >= 2, rig.counts(stamps)
    assert 'time jumped back' in node.log()
    # And forward again to the present.
    rig.stream_until_outputs(2)


def test_sigterm_exits_cleanly(rig, node):
    assert node.alive()
    code = node.stop(signal.SIGTERM)
    log = node.log()
    assert code == 0, log
    assert 'Traceback' not in log, log
