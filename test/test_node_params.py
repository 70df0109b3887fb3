"""magp_node's parameters: one declaration, the same values from rclpy and from a params file,
the shipped defaults file, the README table, and clear errors for bad values."""

import re
import subprocess
import sys

import pytest
import rclpy

from magp_ros.params import RUNTIME_PARAMS, SPECS, Params, declare_parameters, \
    load_params_file

ROOT = __import__('pathlib').Path(__file__).resolve().parent.parent

YAML = """
/**:
  ros__parameters:
    cameras: [head, wrist]
    slop: 1
    max_rate: 7.5
    cloud_stride: 1
    extrinsics:
      head: [0, 0, 1, 0, 0, 0, 1]
    use_sim_time: false
magp_node:
  ros__parameters:
    extrinsics.wrist: [0.1, 0.2, 0.3, 0.0, 0.0, 0.7071068, 0.7071068]
    output_reliability: best_effort
other_node:
  ros__parameters:
    slop: 5.0
"""


def declared(args, name='magp_node'):
    ctx = rclpy.Context()
    rclpy.init(args=['--ros-args', *args], context=ctx)
    try:
        node = rclpy.create_node(name, context=ctx)
        try:
            return declare_parameters(node), node
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_params_file_means_the_same_to_rclpy_and_to_the_loader(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text(YAML)
    from_file = load_params_file(path)
    from_ros, _ = declared(['--params-file', str(path)])
    assert from_file == from_ros
    assert from_file.cameras == ('head', 'wrist')
    assert from_file.slop == 1.0 and from_file.max_rate == 7.5
    assert from_file.output_reliability == 'best_effort'
    assert dict(from_file.extrinsics) == {
        'head': (0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        'wrist': (0.1, 0.2, 0.3, 0.0, 0.0, 0.7071068, 0.7071068)}
    T = from_file.cam_to_world('wrist')
    assert T[:3, 3].tolist() == [0.1, 0.2, 0.3]
    assert abs(T[0, 1] + 1.0) < 1e-6  # 90 degrees about z
    assert from_file.cam_to_world('nobody') is None


def test_defaults_file_holds_the_declared_defaults():
    assert load_params_file(ROOT / 'config' / 'magp.yaml') == Params.from_dict({})
    assert declared([])[0] == Params.from_dict({})


def test_descriptors_say_what_can_change_while_running():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node('magp_node', context=ctx)
        declare_parameters(node)
        assert set(RUNTIME_PARAMS) >= {'slop', 'cloud_stride', 'publish_tokens',
                                       'min_frame_period', 'queue_depth'}
        for spec in SPECS:
            d = node.describe_parameter(spec.name)
            assert d.description == spec.description
            # read-only ones say why (rclpy's refusal names only the parameter)
            assert d.read_only == (spec.name not in RUNTIME_PARAMS), spec.name
            assert ('needs a restart' in d.additional_constraints) == d.read_only, spec.name
        ranges = {s.name: s.range for s in SPECS if s.range}
        assert set(ranges) == {'slop', 'min_frame_period', 'max_rate', 'queue_depth',
                               'cloud_stride', 'sets_in_flight'}
        for name, (lo, hi) in ranges.items():
            d = node.describe_parameter(name)
            r = (d.integer_range or d.floating_point_range)[0]
            assert (r.from_value, r.to_value) == (lo, hi), name
        cameras = node.describe_parameter('cameras')
        assert 'the subscriptions are built at start' in cameras.additional_constraints
        extr = node.describe_parameter('extrinsics.camera')
        assert extr.description and extr.read_only
        assert 'the camera poses are set at start' in extr.additional_constraints
        # the per-camera transports choose what is subscribed to, like image_transport
        for name in ('image_transport.camera', 'depth_transport.camera'):
            d = node.describe_parameter(name)
            assert d.read_only, name
            assert d.additional_constraints.endswith(
                '; needs a restart (the subscriptions are built at start)'), name
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_readme_documents_every_parameter_with_its_default():
    text = (ROOT / 'README.md').read_text()
    section = text[text.index('## Parameters'):text.index('## Geometry tokens')]
    rows = dict(re.findall(r'^\| `([a-z_.<>]+)` \| [^|]+ \| ([^|]+) \|', section, re.M))
    assert set(rows) == {s.name for s in SPECS} | {
        'extrinsics.<camera>', 'image_transport.<camera>', 'depth_transport.<camera>'}
    for spec in SPECS:
        shown = rows[spec.name].strip().strip('`')
        want = spec.default
        if isinstance(want, bool):
            want = str(want).lower()
        elif isinstance(want, list):
            want = '[' + ', '.join(want) + ']'
        elif want == '':
            want = '""'
        assert shown == str(want), spec.name


@pytest.mark.parametrize('values, message', [
    ({'slopp': 0.1}, "unknown magp_node parameter(s) ['slopp']"),
    ({'cameras': []}, 'parameter cameras: needs at least one'),
    ({'cameras': ['a', 'a']}, 'parameter cameras: names must be unique'),
    ({'slop': -0.1}, 'parameter slop: must be a finite number >= 0'),
    ({'output_reliability': 'fast'}, 'parameter output_reliability: must be one of'),
    ({'cloud_stride': 0}, 'parameter cloud_stride: must be >= 1'),
    ({'queue_depth': 0}, 'parameter queue_depth: must be >= 1'),
    ({'slop': 11}, 'parameter slop: must be in [0.0, 10.0], got 11.0'),
    ({'cloud_stride': 65}, 'parameter cloud_stride: must be in [1, 64], got 65'),
    ({'use_depth': 'yes'}, 'parameter use_depth: expected bool'),
    ({'extrinsics.wrist': [0.0] * 7}, "parameter extrinsics.wrist: 'wrist' is not in cameras"),
    ({'extrinsics.camera': [0, 0, 0, 0, 0, 0, 0]},
     'parameter extrinsics.camera: quaternion (qx qy qz qw) is zero'),
    ({'extrinsics.camera': [0, 0, 0, 1]}, 'parameter extrinsics.camera: expected 7 numbers'),
    ({'extrinsics.camera': [0, 0, float('nan'), 0, 0, 0, 1]},
     'parameter extrinsics.camera: values must be finite'),
])
def test_bad_values_name_the_parameter(values, message):
    with pytest.raises(ValueError) as e:
        Params.from_dict(values)
    assert message in str(e.value)


def test_runtime_update_is_validated_and_refuses_restart_only_parameters():
    p = Params.from_dict({'cameras': ['head', 'wrist']})
    q = p.updated({'slop': 1, 'cloud_stride': 4, 'publish_tokens': False})
    assert (q.slop, q.cloud_stride, q.publish_tokens, q.cameras) == (
        1.0, 4, False, ('head', 'wrist'))
    assert p.cloud_stride == 2  # unchanged: Params is frozen
    with pytest.raises(ValueError, match=r'parameter queue_depth: must be >= 1'):
        p.updated({'queue_depth': 0})
    with pytest.raises(ValueError, match=r'^cameras: needs a restart \(the subscriptions'):
        p.updated({'cameras': ['head']})
    with pytest.raises(ValueError, match=r'^resolution: needs a restart \(the model'):
        p.updated({'resolution': 64})
    with pytest.raises(ValueError, match=r'^extrinsics.head: needs a restart \(the camera'):
        p.updated({'extrinsics.head': [0, 0, 0, 0, 0, 0, 1]})
    with pytest.raises(ValueError,
                       match=r'^image_transport.head: needs a restart \(the subscriptions'):
        p.updated({'image_transport.head': 'compressed'})


def test_out_of_range_values_are_refused_at_start_by_rclpy_too():
    with pytest.raises(ValueError, match=r'parameter slop: .*out of range'):
        declared(['-p', 'slop:=20.0'])
    with pytest.raises(ValueError, match=r'parameter cloud_stride: .*out of range'):
        declared(['-p', 'cloud_stride:=100'])


def test_extrinsics_for_an_unlisted_camera_are_refused_by_rclpy_too():
    with pytest.raises(ValueError, match="extrinsics.wrst: 'wrst' is not in cameras"):
        declared(['-p', 'cameras:=[head, wrist]', '-p', 'extrinsics.wrst:=[0,0,0,0,0,0,1]'])


def test_node_with_a_bad_parameter_exits_with_one_clear_line(magp_executable, ros_env):
    done = subprocess.run([magp_executable('magp_node'), '--ros-args', '-p',
                           'output_reliability:=fast'], env=ros_env, capture_output=True,
                          text=True, timeout=120)
    out = done.stdout + done.stderr
    assert done.returncode == 1, out
    assert 'parameter output_reliability: must be one of' in out
    assert 'Traceback' not in out


# A callback running when SIGINT arrives fails on handles rclpy is tearing down, just before
# rclpy.ok() turns False: the node was asked to stop, so it exits 0 without a fatal line. The
# race is simulated: a timer raises rclpy's error and the context shuts down 0.2 s later.
RACE = """
import sys, threading, time, rclpy
from magp_ros import node as N
init = N.MagpNode.__init__
def racing_init(self, *a, **k):
    init(self, *a, **k)
    def fail():
        timer.cancel()
        threading.Thread(target=lambda: (time.sleep(0.2), rclpy.try_shutdown())).start()
        raise RuntimeError("Unable to convert call argument '0' to Python object")
    timer = self.create_timer(0.3, fail)
N.MagpNode.__init__ = racing_init
sys.exit(N.main([]))
"""


@pytest.mark.parametrize('shutdown', [True, False])
def test_an_error_as_the_context_shuts_down_is_a_clean_exit(ros_env, magp_executable, shutdown):
    magp_executable('magp_node')                       # the installed package is fresh
    script = RACE if shutdown else RACE.replace('rclpy.try_shutdown()', 'None')
    done = subprocess.run([sys.executable, '-c', script], env=ros_env, capture_output=True,
                          text=True, timeout=120)
    out = done.stdout + done.stderr
    if shutdown:
        assert done.returncode == 0 and 'Unable to convert' not in out, out
    else:                                              # a real error stays one, in one line
        assert done.returncode == 1 and "RuntimeError: Unable to convert call argument '0'" in out, out
        assert 'Traceback' not in out, out


# -- transports (image_transport, depth_transport, per camera) --------------------------------

TRANSPORT_YAML = """
/**:
  ros__parameters:
    cameras: [head, wrist, left]
    image_transport: compressed
    image_transport.wrist: raw
    depth_transport:
      left: compressedDepth
"""


def test_transports_mean_the_same_to_rclpy_and_to_the_loader(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text(TRANSPORT_YAML)
    from_file = load_params_file(path)
    from_ros, _ = declared(['--params-file', str(path)])
    assert from_file == from_ros
    p = from_file
    assert [p.transport(c, 'image') for c in p.cameras] == ['compressed', 'raw', 'compressed']
    assert [p.transport(c, 'depth') for c in p.cameras] == ['raw', 'raw', 'compressedDepth']
    assert p.topic('head', 'image') == 'head/image_raw/compressed'
    assert p.topic('wrist', 'image') == 'wrist/image_raw'
    assert p.topic('left', 'depth') == 'left/depth/image_raw/compressedDepth'
    assert p.topic('left', 'camera_info') == 'left/camera_info'
    assert Params.from_dict(p.to_dict()) == p


@pytest.mark.parametrize('values, message', [
    ({'image_transport': 'theora'}, "parameter image_transport: must be one of ('raw', "
                                    "'compressed')"),
    ({'depth_transport': 'compressed'}, 'parameter depth_transport: must be one of'),
    ({'image_transport.camera': 'compressedDepth'},
     'parameter image_transport.camera: must be one of'),
    ({'depth_transport.wrist': 'raw'}, "parameter depth_transport.wrist: 'wrist' is not in "
                                       'cameras'),
])
def test_bad_transports_name_the_parameter(values, message):
    with pytest.raises(ValueError) as e:
        Params.from_dict(values)
    assert message in str(e.value)


def test_transport_for_an_unlisted_camera_is_refused_by_rclpy_too():
    with pytest.raises(ValueError, match="image_transport.wrst: 'wrst' is not in cameras"):
        declared(['-p', 'cameras:=[head, wrist]', '-p', 'image_transport.wrst:=compressed'])
