"""magp_node under use_sim_time with max_rate: stamps come from the simulation (/clock), the
node's latency and diagnostics use that clock, and the output rate is capped."""

import signal
import time

import pytest

import msg_adapters as ma
from magp_ros.training.synth import sample_views
from test_node_rig import Rig, start_node

CAMERAS = ['cam_a', 'cam_b']
W, H = 160, 120
SIM_START = 1000 * 1_000_000_000  # the simulation starts at t = 1000 s
MAX_RATE = 2.0


@pytest.fixture(scope='module')
def scene():
    return sample_views(seed=5, n_views=2, width=W, height=H, kind='shelf')


@pytest.fixture(scope='module')
def node(magp_executable, ros_env, tmp_path_factory, scene):
    proc = start_node(magp_executable('magp_node'), ros_env, tmp_path_factory.mktemp('node_sim'),
                      CAMERAS, scene, '-p', 'use_sim_time:=true', '-p', f'max_rate:={MAX_RATE}')
    yield proc
    proc.stop(signal.SIGKILL)


@pytest.fixture(scope='module')
def rig(node, scene):
    from rosgraph_msgs.msg import Clock
    r = Rig(CAMERAS, scene)
    r.clock = r.node.create_publisher(Clock, '/clock', 10)
    r.wait_connected(node)
    yield r
    r.close()


def sim_stream(rig, start_ns, seconds, rate=10.0):
    """Frames at ``rate`` with /clock running in step with them (real time = sim time)."""
    from rosgraph_msgs.msg import Clock
    stamps = []
    period_ns = int(1e9 / rate)
    for k in range(int(seconds * rate)):
        st = start_ns + k * period_ns
        rig.clock.publish(Clock(clock=ma.ns_to_stamp(st)))
        rig.publish(st)
        stamps.append(st)
        time.sleep(1.0 / rate)
    return stamps


def test_sim_time_stamps_and_max_rate(rig, node):
    sim_stream(rig, SIM_START, 1.0)  # warm up
    t0 = time.monotonic()
    stamps = sim_stream(rig, SIM_START + 1_000_000_000, 5.0)
    time.sleep(1.0)
    out = rig.stamps_out('/magp/points', stamps)
    assert len(out) >= 2, rig.counts(stamps)
    # Capped: at most MAX_RATE sets per second of stream (+1 for the edges).
    assert len(out) <= MAX_RATE * 5.0 + 1, out
    # Every output topic has the sim-time stamps of the same sets.
    for topic in rig.output_topics:
        assert set(rig.stamps_out(topic, rig.own_stamps(topic, stamps))) == set(
            rig.own_stamps(topic, out)), topic
    # Diagnostics: stamped with the sim clock, latency measured on it too.
    diag = [d for t, _, _, d in rig.diagnostics
            if t > t0 + 2.0 and float(d['output rate (Hz)']) > 0]
    assert diag, rig.diagnostics
    sim_now = stamps[-1]
    assert abs(rig.diagnostic_stamps[-1] - sim_now) < 5_000_000_000
    assert 0 < float(diag[-1]['latency p50 (ms)']) < 3000
    assert int(diag[-1]['sets dropped (model busy)']) > 0  # the cap dropped some


def test_sigint_exits_cleanly(rig, node):
    code = node.stop(signal.SIGINT)
    log = node.log()
    assert code == 0 and 'Traceback' not in log, log
