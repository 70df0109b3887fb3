"""TokenSubscriber against real publishers over DDS (rclpy, two nodes, one executor)."""
import time

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy

from geometry_msgs.msg import PoseArray
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

import msg_adapters
from magp_ros.policy import TokenSubscriber


def _pose(i):
    T = np.eye(4)
    a = 0.3 * i
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = [0.1 * i, -0.2, 1.0 + i]
    return T


def _header(stamp_ns, frame='world'):
    return Header(stamp=msg_adapters.ns_to_stamp(stamp_ns), frame_id=frame)


@pytest.fixture
def graph():
    rclpy.init()
    pub_node = rclpy.create_node('token_publisher')
    sub_node = rclpy.create_node('token_consumer')
    ex = SingleThreadedExecutor()
    ex.add_node(pub_node)
    ex.add_node(sub_node)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pubs = (pub_node.create_publisher(PointCloud2, 'magp/tokens', qos),
            pub_node.create_publisher(PoseArray, 'magp/poses', qos))
    yield pub_node, sub_node, ex, pubs
    ex.shutdown()
    pub_node.destroy_node()
    sub_node.destroy_node()
    rclpy.try_shutdown()


def _spin_until(ex, cond, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
        if cond():
            return True
    return False


def _wait_matched(ex, pub, timeout=10.0):
    assert _spin_until(ex, lambda: pub.get_subscription_count() > 0, timeout), 'no subscriber matched'


def _send(pubs, stamp_ns, tokens, poses=None, poses_first=True):
    tmsg = msg_adapters.tokens_to_msg(tokens, header=_header(stamp_ns))
    pmsg = None
    if poses is not None:
        pmsg = PoseArray(header=_header(stamp_ns), poses=[msg_adapters.matrix_to_pose(T) for T in poses])
    if pmsg is not None and poses_first:
        pubs[1].publish(pmsg)
    pubs[0].publish(tmsg)
    if pmsg is not None and not poses_first:
        pubs[1].publish(pmsg)


def test_latest_pairs_tokens_with_poses_and_follows_view_count(graph):
    pub_node, sub_node, ex, pubs = graph
    got = []
    sub = TokenSubscriber(sub_node, callback=lambda *a: got.append(a))
    assert sub.latest() is None
    _wait_matched(ex, pubs[0])
    _wait_matched(ex, pubs[1])
    rng = np.random.default_rng(0)

    for i, (views, poses_first) in enumerate([(2, True), (3, False), (1, True)]):
        stamp = 1_700_000_000_123_456_789 + i * 100_000_000
        tokens = rng.standard_normal((views, 13, 20)).astype(np.float32)
        poses = [_pose(v) for v in range(views)]
        _send(pubs, stamp, tokens, poses, poses_first)
        assert _spin_until(ex, lambda: len(got) == i + 1 and got[-1][2] is not None), \
            f'set {i} ({views} views) not handed over with its poses: {[(g[0], g[2] is None) for g in got]}'
        s, t, p = sub.latest()
        assert s == stamp and got[-1][0] == stamp
        assert t.dtype.is_floating_point and tuple(t.shape) == (views, 13, 20)
        assert np.array_equal(t.numpy(), tokens)
        assert p.shape == (views, 4, 4)
        np.testing.assert_allclose(p, np.stack(poses), atol=1e-9)
        assert sub.frame_id == 'world'
    assert len(got) == 3


def test_tokens_without_poses_and_mismatched_poses(graph):
    pub_node, sub_node, ex, pubs = graph
    got = []
    sub = TokenSubscriber(sub_node, callback=lambda *a: got.append(a))
    _wait_matched(ex, pubs[0])
    _wait_matched(ex, pubs[1])
    tok = np.ones((2, 5, 8), np.float32)
    # no poses for this one: handed over (poses None) once the next set arrives
    _send(pubs, 10_000, tok)
    assert _spin_until(ex, lambda: sub.latest() is not None)
    assert sub.latest()[0] == 10_000 and sub.latest()[2] is None
    # poses of the wrong count at the same stamp: tokens kept, poses None
    _send(pubs, 20_000, 2 * tok, [_pose(0)])
    assert _spin_until(ex, lambda: len(got) >= 1 and got[0][0] == 10_000)
    assert got[0][2] is None
    _send(pubs, 30_000, 3 * tok, [_pose(0), _pose(1)])
    assert _spin_until(ex, lambda: any(g[0] == 30_000 for g in got))
    by_stamp = {g[0]: g for g in got}
    assert by_stamp[20_000][2] is None
    assert by_stamp[30_000][2].shape == (2, 4, 4)
    assert float(by_stamp[30_000][1][0, 0, 0]) == 3.0


def test_malformed_messages_are_skipped(graph):
    pub_node, sub_node, ex, pubs = graph
    got = []
    sub = TokenSubscriber(sub_node, poses_topic=None, callback=lambda *a: got.append(a))
    _wait_matched(ex, pubs[0])
    good = msg_adapters.tokens_to_msg(np.zeros((2, 4, 6), np.float32), header=_header(5))
    bad_field = msg_adapters.tokens_to_msg(np.zeros((2, 4, 6), np.float32), header=_header(6))
    bad_field.fields = [PointField(name='x', offset=0, datatype=PointField.FLOAT32, count=6)]
    short = msg_adapters.tokens_to_msg(np.zeros((2, 4, 6), np.float32), header=_header(7))
    short.data = short.data[:-4]
    nan = msg_adapters.tokens_to_msg(np.full((2, 4, 6), np.nan, np.float32), header=_header(8))
    for m in (bad_field, short, nan, good):
        pubs[0].publish(m)
    assert _spin_until(ex, lambda: len(got) == 1)
    _spin_until(ex, lambda: sub.rejected == 3, timeout=2.0)
    assert sub.rejected == 3 and sub.received == 1
    assert got[0][0] == 5 and got[0][2] is None
    assert tuple(got[0][1].shape) == (2, 4, 6)
