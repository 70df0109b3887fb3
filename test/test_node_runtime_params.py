"""magp_node's runtime parameters over DDS: the node runs as its own process, this process
publishes two synthetic cameras and sets parameters with rclpy's AsyncParameterClient, as
`ros2 param set` does. A change is accepted and shows in the outputs from the next set on; an
out-of-range or read-only one is refused with its reason and changes nothing.
"""

import signal
import time

import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

from magp_ros.training.synth import sample_views
from test_node_rig import Rig, start_node

CAMERAS = ['head', 'wrist']
W, H = 160, 120
POINTS = {n: 2 * len(range(0, W, n)) * len(range(0, H, n)) for n in (2, 4)}


@pytest.fixture(scope='module')
def scene():
    return sample_views(seed=7, n_views=2, width=W, height=H, kind='tabletop')


@pytest.fixture(scope='module')
def node(magp_executable, ros_env, tmp_path_factory, scene):
    proc = start_node(magp_executable('magp_node'), ros_env, tmp_path_factory.mktemp('runtime_params'),
                      CAMERAS, scene)
    yield proc
    proc.stop(signal.SIGKILL)


@pytest.fixture(scope='module')
def rig(node, scene):
    r = Rig(CAMERAS, scene)
    r.wait_connected(node)
    r.stream(1.0)  # warm-up
    yield r
    r.close()


@pytest.fixture(scope='module')
def client(rig):
    c = AsyncParameterClient(rig.node, 'magp_node')
    assert c.wait_for_services(timeout_sec=60.0)
    return c


def wait(future, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not future.done():  # the rig's executor thread completes it
        assert time.monotonic() < deadline, 'no answer from the parameter service'
        time.sleep(0.02)
    return future.result()


def set_params(client, **values):
    """[(successful, reason)] per parameter; the node has applied them when it answers."""
    res = wait(client.set_parameters([Parameter(k, value=v) for k, v in values.items()]))
    return [(r.successful, r.reason) for r in res.results]


def get(client, *names):
    res = wait(client.get_parameters(list(names)))
    return [parameter_value_to_python(v) for v in res.values]


def sizes(rig, since):
    """Point counts of the clouds that arrived after ``since`` (monotonic)."""
    return [m.width * m.height for _, m, _ in rig.outputs('/magp/points', since=since)]


def test_descriptors_over_dds(client):
    res = wait(client.describe_parameters(['slop', 'cloud_stride', 'cameras']))
    slop, stride, cameras = res.descriptors
    assert not slop.read_only and (slop.floating_point_range[0].from_value,
                                   slop.floating_point_range[0].to_value) == (0.0, 10.0)
    assert not stride.read_only and (stride.integer_range[0].from_value,
                                     stride.integer_range[0].to_value) == (1, 64)
    assert cameras.read_only
    assert 'needs a restart (the subscriptions are built at start)' in \
        cameras.additional_constraints


def test_cloud_stride_changes_the_cloud_from_the_next_set(rig, client, node):
    rig.stream_until_outputs(2)
    assert set(sizes(rig, 0)) <= {POINTS[2]}, set(sizes(rig, 0))  # almost all depth is valid:
    assert max(sizes(rig, 0)) > 0.95 * POINTS[2]                  # the count is the stride's
    assert set_params(client, cloud_stride=4) == [(True, '')]
    t_set = time.monotonic()
    assert get(client, 'cloud_stride') == [4]
    # At most the one set the model was already running comes out at the old stride.
    rig.stream(60.0, until=lambda _: len(sizes(rig, t_set)) >= 3)
    got = sizes(rig, t_set)
    assert len(got) >= 3, node.log()
    assert all(0.95 * POINTS[4] < n <= POINTS[4] for n in got[1:]), got
    assert set_params(client, cloud_stride=2) == [(True, '')]
    t_back = time.monotonic()
    rig.stream(60.0, until=lambda _: len(sizes(rig, t_back)) >= 2)
    assert sizes(rig, t_back)[-1] > 0.95 * POINTS[2]


def test_publish_tokens_off_and_on(rig, client):
    assert set_params(client, publish_tokens=False) == [(True, '')]
    t_off = time.time_ns()  # every frame stamped after this is processed without tokens
    stamps = rig.stream(60.0, until=lambda st: len(rig.stamps_out('/magp/points', st)) >= 3)
    after = [s for s in stamps if s > t_off]
    assert len(rig.stamps_out('/magp/points', after)) >= 3
    assert rig.stamps_out('/magp/tokens', after) == []
    assert set_params(client, publish_tokens=True) == [(True, '')]
    stamps = rig.stream(60.0, until=lambda st: len(rig.stamps_out('/magp/tokens', st)) >= 2)
    assert len(rig.stamps_out('/magp/tokens', stamps)) >= 2


def test_slop_narrower_than_the_rig_stops_sets(rig, client):
    # The rig stamps the wrist 2 ms after the head: a 1 ms slop matches no pair.
    assert set_params(client, slop=0.001) == [(True, '')]
    time.sleep(1.0)  # lets the set the model may be running come out
    stamps = rig.stream(2.0)
    assert rig.stamps_out('/magp/points', stamps) == []
    assert set_params(client, slop=0.03) == [(True, '')]
    stamps = rig.stream(60.0, until=lambda st: len(rig.stamps_out('/magp/points', st)) >= 2)
    assert len(rig.stamps_out('/magp/points', stamps)) >= 2


def test_min_frame_period_emits_a_set_without_waiting_for_the_next_frame(rig, client):
    def last_frame_comes_out(period):
        assert set_params(client, min_frame_period=period) == [(True, '')]
        rig.stream(0.5)
        time.sleep(3.0)  # the model finishes what it had
        t0 = time.monotonic()
        stamp = rig.publish(time.time_ns())['head']  # one frame, then nothing
        rig.wait_for(lambda: rig.stamps_out('/magp/points', [stamp]), timeout=10.0)
        return bool(rig.stamps_out('/magp/points', [stamp])), time.monotonic() - t0

    out, _ = last_frame_comes_out(0.0)
    assert not out  # 0: waits for the next frame to prove the set is the best match
    out, took = last_frame_comes_out(0.09)  # a bit under the rig's 10 Hz frame period
    assert out, took
    assert set_params(client, min_frame_period=0.0) == [(True, '')]


def test_queue_depth_and_max_rate_are_accepted(rig, client):
    assert set_params(client, queue_depth=1, max_rate=2.5) == [(True, ''), (True, '')]
    assert get(client, 'queue_depth', 'max_rate') == [1, 2.5]
    stamps = rig.stream(60.0, until=lambda st: len(rig.stamps_out('/magp/points', st)) >= 2)
    assert len(rig.stamps_out('/magp/points', stamps)) >= 2
    assert set_params(client, queue_depth=2, max_rate=0.0) == [(True, ''), (True, '')]


def test_out_of_range_and_read_only_values_are_refused(rig, client, node):
    before = get(client, 'cloud_stride', 'slop', 'queue_depth', 'cameras', 'resolution')
    res = set_params(client, cloud_stride=0, slop=11.0, queue_depth=101)
    assert [ok for ok, _ in res] == [False] * 3
    assert res[0][1].startswith('Parameter cloud_stride out of range'), res
    assert res[1][1].startswith('Parameter slop out of range'), res
    assert res[2][1].startswith('Parameter queue_depth out of range'), res
    # An integer for a double skips rclpy's range check; the node's own check refuses it.
    assert set_params(client, slop=11) == [(False, 'parameter slop: must be in [0.0, 10.0], '
                                                   'got 11.0')]
    res = set_params(client, cameras=['head'], resolution=64)
    assert res == [(False, 'Trying to set a read-only parameter: cameras.'),
                   (False, 'Trying to set a read-only parameter: resolution.')]
    assert get(client, 'cloud_stride', 'slop', 'queue_depth', 'cameras', 'resolution') == before
    types = list(wait(client.get_parameter_types(['slop'])).types)
    assert types == [ParameterType.PARAMETER_DOUBLE]
    stamps = rig.stream(60.0, until=lambda st: len(rig.stamps_out('/magp/points', st)) >= 1)
    assert rig.stamps_out('/magp/points', stamps), node.log()
    assert node.alive()
