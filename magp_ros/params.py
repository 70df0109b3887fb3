"""The parameters of magp_node, declared in one place.

`SPECS` lists every parameter (name, type, default, description). The node declares them
with rclpy ParameterDescriptors (`declare_parameters`); the bag replay reads the same names
from a ROS 2 params file (`load_params_file`). Both give a frozen `Params`, so a YAML file
means exactly the same thing live and offline.

``extrinsics.<camera>``, ``image_transport.<camera>`` and ``depth_transport.<camera>`` are
per camera, so their names depend on ``cameras``: they are declared after ``cameras`` has been
read.
"""

from dataclasses import dataclass, field
import math
import types

import numpy as np

__all__ = [
    'EXTRINSICS_PREFIX',
    'PER_CAMERA_PREFIXES',
    'TRANSPORTS',
    'NODE_NAME',
    'Params',
    'RUNTIME_PARAMS',
    'ParamSpec',
    'SPECS',
    'declare_parameters',
    'load_params_file',
    'pose7_to_matrix',
]

NODE_NAME = 'magp_node'
EXTRINSICS_PREFIX = 'extrinsics.'
RELIABILITIES = ('reliable', 'best_effort')
# image_transport transports per input kind, and the suffix each adds to the topic.
TRANSPORTS = {'image': ('raw', 'compressed'), 'depth': ('raw', 'compressedDepth')}
TRANSPORT_SUFFIX = {'raw': '', 'compressed': '/compressed', 'compressedDepth': '/compressedDepth'}
TRANSPORT_PARAMS = {'image': 'image_transport', 'depth': 'depth_transport'}
IMAGE_TRANSPORT_PREFIX = 'image_transport.'
DEPTH_TRANSPORT_PREFIX = 'depth_transport.'
TRANSPORT_PREFIXES = {'image': IMAGE_TRANSPORT_PREFIX, 'depth': DEPTH_TRANSPORT_PREFIX}
# Per-camera input kinds and the parameter naming each one's topic.
TOPIC_PARAMS = {
    'image': 'image_topic',
    'camera_info': 'camera_info_topic',
    'depth': 'depth_topic',
    'pose': 'pose_topic',
}
# ROS-wide parameters a params file may carry for any node; not ours, not an error.
_ROS_PARAMS = ('use_sim_time', 'start_type_description_service')


# Why a parameter that cannot change while the node runs needs a restart.
_SUBSCRIPTIONS = 'needs a restart (the subscriptions are built at start)'
_MODEL = 'needs a restart (the model is loaded at start)'
_PUBLISHERS = 'needs a restart (the publishers are created at start)'
_FRAMES = 'needs a restart (the extrinsics and pose topics are given in it)'
_WORKERS = 'needs a restart (the worker threads are started at start)'


@dataclass(frozen=True)
class ParamSpec:
    """One parameter. ``default`` None means optional with no value (not set).

    ``range``: (lowest, highest) allowed value, given to ROS as the descriptor's
    integer_range / floating_point_range. ``restart``: why a change needs a restart; empty
    for the parameters that can change while the node runs (`RUNTIME_PARAMS`).
    """

    name: str
    type: str  # 'bool', 'integer', 'double', 'string', 'string[]', 'integer[]', 'double[]'
    default: object
    description: str
    constraints: str = ''
    range: tuple = None
    restart: str = _MODEL


SPECS = (
    ParamSpec('cameras', 'string[]', ['camera'],
              'Camera namespaces, in output order (views of the model, poses, token rows).',
              restart=_SUBSCRIPTIONS),
    ParamSpec('image_topic', 'string', 'image_raw',
              'sensor_msgs/Image topic, relative to each camera namespace.',
              restart=_SUBSCRIPTIONS),
    ParamSpec('camera_info_topic', 'string', 'camera_info',
              'sensor_msgs/CameraInfo topic, relative to each camera namespace.',
              restart=_SUBSCRIPTIONS),
    ParamSpec('depth_topic', 'string', 'depth/image_raw',
              'Depth sensor_msgs/Image (16UC1 mm or 32FC1 m, registered to the colour image), '
              'relative to each camera namespace.',
              restart=_SUBSCRIPTIONS),
    ParamSpec('image_transport', 'string', 'raw',
              'How images arrive: raw (sensor_msgs/Image on image_topic) or compressed '
              '(sensor_msgs/CompressedImage, jpeg or png, on image_topic + /compressed). '
              'image_transport.<camera> overrides it for one camera.',
              'raw | compressed', restart=_SUBSCRIPTIONS),
    ParamSpec('depth_transport', 'string', 'raw',
              'How depth arrives: raw (sensor_msgs/Image on depth_topic) or compressedDepth '
              '(compressed_depth_image_transport\'s png format on depth_topic + '
              '/compressedDepth). depth_transport.<camera> overrides it for one camera.',
              'raw | compressedDepth', restart=_SUBSCRIPTIONS),
    ParamSpec('use_depth', 'bool', True,
              'Subscribe to depth; a camera that sends none gets the model\'s depth '
              'placeholder.',
              restart=_SUBSCRIPTIONS),
    ParamSpec('use_camera_info', 'bool', True,
              'Subscribe to camera info; a camera that sends none gets predicted intrinsics.',
              restart=_SUBSCRIPTIONS),
    ParamSpec('pose_topic', 'string', '',
              'geometry_msgs/PoseStamped of the camera optical frame in world_frame, relative '
              'to each camera namespace, for moving cameras; empty = off. Overrides '
              'extrinsics.<camera> while it is fresh (within slop).',
              restart=_SUBSCRIPTIONS),
    ParamSpec('world_frame', 'string', 'world',
              'Frame of extrinsics, poses and the fused cloud. When no camera pose is known '
              'the outputs are in the first camera\'s optical frame and say so in frame_id.',
              restart=_FRAMES),
    ParamSpec('slop', 'double', 0.03,
              'Approximate-time synchronisation: largest stamp span of one set (s); camera '
              'info, depth and poses are matched by nearest stamp within it.',
              '0 to 10 (s)',
              range=(0.0, 10.0), restart=''),
    ParamSpec('min_frame_period', 'double', 0.0,
              'Lower bound on the time between two frames of one camera (s), as '
              'message_filters\' inter-message lower bound. 0 = a set is emitted when the next '
              'frame proves it is the best match (one frame of latency); set a bit under the '
              'cameras\' frame period to emit sets as soon as they are complete.',
              '0 to 10 (s)',
              range=(0.0, 10.0), restart=''),
    ParamSpec('max_rate', 'double', 0.0,
              'Most output sets per second (Hz); 0 = as fast as the model runs.',
              '0 to 1000 (Hz)',
              range=(0.0, 1000.0), restart=''),
    ParamSpec('queue_depth', 'integer', 2,
              'Complete sets that may wait for the model while it is busy; when full, the '
              'oldest waiting set is dropped. 1 = only the newest waits (lowest latency); 2 '
              'rides out one slow set without a drop when the model keeps up on average.',
              '1 to 100',
              range=(1, 100), restart=''),
    ParamSpec('sets_in_flight', 'integer', 0,
              'Sets the model works on at once, each on its own thread; outputs are still '
              'published in the order the sets were taken. A second set uses the core one '
              'model thread leaves idle, at some latency per set; 0 = 2 where the cores are at '
              'least twice num_threads, else 1.', '0 to 8',
              range=(0, 8), restart=_WORKERS),
    ParamSpec('resolution', 'integer', 0,
              'Model input width in pixels (height follows the images\' aspect ratio, both '
              'rounded to the patch size); 0 = the model\'s default.', '>= 0',
              restart=_MODEL),
    ParamSpec('weights', 'string', '',
              'Path to a .safetensors weights file; empty = the shipped weights.',
              restart=_MODEL),
    ParamSpec('device', 'string', 'cpu', 'Torch device: cpu, or cuda[:N] when torch has it.',
              restart=_MODEL),
    ParamSpec('num_threads', 'integer', 0,
              'Threads of torch and of the BLAS under numpy, scipy and OpenCV; 0 = every core '
              'but one (at least one), leaving a core to DDS and the executor.', '>= 0',
              restart=_MODEL),
    ParamSpec('cloud_stride', 'integer', 2,
              'magp/points takes every n-th pixel of each camera in x and y (1 = every pixel; '
              'the model predicts at its input resolution, so 2 loses little and sends a '
              'quarter of the data).', '1 to 64',
              range=(1, 64), restart=''),
    ParamSpec('publish_tokens', 'bool', True, 'Publish magp/tokens (geometry tokens).',
              restart=''),
    ParamSpec('output_reliability', 'string', 'reliable',
              'QoS reliability of the outputs: reliable or best_effort.',
              'reliable | best_effort',
              restart=_PUBLISHERS),
)

_SPEC_BY_NAME = {s.name: s for s in SPECS}
# Parameters the node accepts through its set-parameters services while it runs; each takes
# effect from the next synchronised set on.
RUNTIME_PARAMS = tuple(s.name for s in SPECS if not s.restart)
EXTRINSICS_RESTART = 'needs a restart (the camera poses are set at start)'
EXTRINSICS_DESCRIPTION = (
    'Pose of this camera\'s optical frame (x right, y down, z forward) in world_frame: '
    '[x, y, z, qx, qy, qz, qw] in metres; not set = unknown (predicted).')
TRANSPORT_DESCRIPTIONS = {
    'image': 'This camera\'s image transport (raw | compressed); empty = image_transport.',
    'depth': 'This camera\'s depth transport (raw | compressedDepth); empty = '
             'depth_transport.',
}
PER_CAMERA_PREFIXES = (EXTRINSICS_PREFIX, IMAGE_TRANSPORT_PREFIX, DEPTH_TRANSPORT_PREFIX)


def pose7_to_matrix(values):
    """[x y z qx qy qz qw] -> 4x4 float64 camera-to-world; the quaternion is normalised."""
    x, y, z, qx, qy, qz, qw = (float(v) for v in values)
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
        [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
        [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
    ]
    T[:3, 3] = (x, y, z)
    return T


def join_topic(namespace, name):
    """``camera`` + ``image_raw`` -> ``camera/image_raw`` (relative stays relative)."""
    namespace = namespace.rstrip('/')
    name = name.strip('/')
    if not namespace:
        return name
    return f'{namespace}/{name}'


@dataclass(frozen=True)
class Params:
    """Validated magp_node parameters. Build with `from_dict`, `declare_parameters` or
    `load_params_file`; see `SPECS` for the meaning of each field."""

    cameras: tuple = ('camera',)
    image_topic: str = 'image_raw'
    camera_info_topic: str = 'camera_info'
    depth_topic: str = 'depth/image_raw'
    image_transport: str = 'raw'
    depth_transport: str = 'raw'
    use_depth: bool = True
    use_camera_info: bool = True
    pose_topic: str = ''
    world_frame: str = 'world'
    slop: float = 0.03
    min_frame_period: float = 0.0
    max_rate: float = 0.0
    queue_depth: int = 2
    sets_in_flight: int = 0
    resolution: int = 0
    weights: str = ''
    device: str = 'cpu'
    num_threads: int = 0
    cloud_stride: int = 2
    publish_tokens: bool = True
    output_reliability: str = 'reliable'
    # camera -> (x, y, z, qx, qy, qz, qw); read only.
    extrinsics: types.MappingProxyType = field(
        default_factory=lambda: types.MappingProxyType({}))
    # kind ('image' | 'depth') -> {camera: transport} for cameras overriding the node-wide
    # transport; read only.
    transports: types.MappingProxyType = field(
        default_factory=lambda: types.MappingProxyType({}))
    # Names in the source that are not magp_node parameters (reported, not fatal).
    ignored: tuple = ()

    @classmethod
    def from_dict(cls, values, ignored=()):
        """Validate flat ``name -> value`` (``extrinsics.<camera>`` included).

        Missing names take their defaults. Raises ValueError naming the parameter for a bad
        value or an unknown name.
        """
        values = dict(values)
        extr = {}
        for name in [n for n in values if n.startswith(EXTRINSICS_PREFIX)]:
            extr[name[len(EXTRINSICS_PREFIX):]] = values.pop(name)
        per_cam_transport = {kind: {} for kind in TRANSPORT_PREFIXES}
        for kind, prefix in TRANSPORT_PREFIXES.items():
            for name in [n for n in values if n.startswith(prefix)]:
                per_cam_transport[kind][name[len(prefix):]] = values.pop(name)
        unknown = sorted(set(values) - set(_SPEC_BY_NAME))
        if unknown:
            raise ValueError(f'unknown magp_node parameter(s) {unknown}; known: '
                             f'{sorted(_SPEC_BY_NAME)} and '
                             f'{", ".join(p + "<camera>" for p in PER_CAMERA_PREFIXES)}')
        kw = {}
        for spec in SPECS:
            value = values.get(spec.name, spec.default)
            kw[spec.name] = _coerce(spec, value)

        cameras = tuple(kw['cameras'])
        if not cameras:
            raise ValueError('parameter cameras: needs at least one camera namespace')
        for cam in cameras:
            if not cam or cam.strip() != cam or not cam.strip('/'):
                raise ValueError(f'parameter cameras: {cam!r} is not a usable namespace')
        if len(set(cameras)) != len(cameras):
            raise ValueError(f'parameter cameras: names must be unique, got {list(cameras)}')
        kw['cameras'] = cameras
        if not kw['image_topic'].strip('/'):
            raise ValueError('parameter image_topic: must not be empty')
        for name in ('slop', 'min_frame_period', 'max_rate'):
            if not (math.isfinite(kw[name]) and kw[name] >= 0):
                raise ValueError(f'parameter {name}: must be a finite number >= 0, got '
                                 f'{kw[name]}')
        for name in ('num_threads', 'resolution'):
            if kw[name] < 0:
                raise ValueError(f'parameter {name}: must be >= 0, got {kw[name]}')
        if kw['queue_depth'] < 1:
            raise ValueError(f'parameter queue_depth: must be >= 1, got {kw["queue_depth"]}')
        if kw['cloud_stride'] < 1:
            raise ValueError(f'parameter cloud_stride: must be >= 1, got {kw["cloud_stride"]}')
        if kw['output_reliability'] not in RELIABILITIES:
            raise ValueError(f'parameter output_reliability: must be one of {RELIABILITIES}, '
                             f'got {kw["output_reliability"]!r}')
        if not (kw['device'] == 'cpu' or kw['device'].startswith('cuda')):
            raise ValueError(f"parameter device: must be 'cpu' or 'cuda[:N]', got "
                             f"{kw['device']!r}")
        if not kw['world_frame']:
            raise ValueError('parameter world_frame: must not be empty')
        for spec in SPECS:
            if spec.range is not None and not spec.range[0] <= kw[spec.name] <= spec.range[1]:
                raise ValueError(f'parameter {spec.name}: must be in [{spec.range[0]}, '
                                 f'{spec.range[1]}], got {kw[spec.name]}')

        checked = {}
        for cam, value in extr.items():
            if cam not in cameras:
                raise ValueError(f'parameter {EXTRINSICS_PREFIX}{cam}: {cam!r} is not in '
                                 f'cameras {list(cameras)}')
            if value is None:
                continue
            checked[cam] = _check_pose7(f'{EXTRINSICS_PREFIX}{cam}', value)
        kw['extrinsics'] = types.MappingProxyType(checked)
        for kind, param in TRANSPORT_PARAMS.items():
            if kw[param] not in TRANSPORTS[kind]:
                raise ValueError(f'parameter {param}: must be one of {TRANSPORTS[kind]}, got '
                                 f'{kw[param]!r}')
        overrides = {}
        for kind, prefix in TRANSPORT_PREFIXES.items():
            overrides[kind] = {}
            for cam, value in per_cam_transport[kind].items():
                name = f'{prefix}{cam}'
                if cam not in cameras:
                    raise ValueError(f'parameter {name}: {cam!r} is not in cameras '
                                     f'{list(cameras)}')
                if value is None or value == '':
                    continue                 # not set: the node-wide transport
                if value not in TRANSPORTS[kind]:
                    raise ValueError(f'parameter {name}: must be one of {TRANSPORTS[kind]} or '
                                     f'empty, got {value!r}')
                if value != kw[TRANSPORT_PARAMS[kind]]:
                    overrides[kind][cam] = value
            overrides[kind] = types.MappingProxyType(overrides[kind])
        kw['transports'] = types.MappingProxyType(overrides)
        return cls(ignored=tuple(ignored), **kw)

    def updated(self, changes):
        """A new `Params` with ``changes`` (name -> value) applied, validated as a whole.

        Raises ValueError naming the parameter: for a bad value, or for one that cannot
        change while the node runs (with why it needs a restart)."""
        for name in changes:
            spec = _SPEC_BY_NAME.get(name)
            if spec is None and name.startswith(EXTRINSICS_PREFIX):
                raise ValueError(f'{name}: {EXTRINSICS_RESTART}')
            if spec is None and name.startswith(tuple(TRANSPORT_PREFIXES.values())):
                raise ValueError(f'{name}: {_SUBSCRIPTIONS}')
            if spec is None:
                raise ValueError(f'unknown magp_node parameter {name!r}')
            if spec.restart:
                raise ValueError(f'{name}: {spec.restart}')
        return Params.from_dict({**self.to_dict(), **changes}, ignored=self.ignored)

    def __reduce__(self):
        # the read-only extrinsics mapping does not pickle (replay workers): rebuilt from the
        # flat values, which validates them again
        return Params.from_dict, (self.to_dict(), self.ignored)

    # -- derived values -----------------------------------------------------------------------

    @property
    def slop_ns(self):
        return int(round(self.slop * 1e9))

    @property
    def min_frame_period_ns(self):
        return int(round(self.min_frame_period * 1e9))

    def transport(self, camera, kind):
        """'raw', 'compressed' or 'compressedDepth': how ``camera``'s ``kind`` input
        arrives (always 'raw' for camera_info and pose)."""
        if kind not in TRANSPORT_PARAMS:
            return 'raw'
        return self.transports.get(kind, {}).get(camera, getattr(self, TRANSPORT_PARAMS[kind]))

    def topic(self, camera, kind):
        """Relative input topic of ``camera`` for kind image|camera_info|depth|pose: with a
        compressed transport, the transport's topic (``image_raw/compressed``)."""
        return join_topic(camera, getattr(self, TOPIC_PARAMS[kind])) + \
            TRANSPORT_SUFFIX[self.transport(camera, kind)]

    def input_kinds(self):
        """The input kinds the node subscribes to for every camera."""
        kinds = ['image']
        if self.use_camera_info:
            kinds.append('camera_info')
        if self.use_depth:
            kinds.append('depth')
        if self.pose_topic:
            kinds.append('pose')
        return kinds

    def cam_to_world(self, camera):
        """4x4 float64 from ``extrinsics.<camera>``, or None when not given."""
        pose = self.extrinsics.get(camera)
        return None if pose is None else pose7_to_matrix(pose)

    def to_dict(self):
        """Flat ``name -> value`` (YAML/rclpy types), the inverse of `from_dict`."""
        out = {}
        for spec in SPECS:
            value = getattr(self, spec.name)
            if isinstance(value, tuple):
                value = list(value)
            if value is not None:
                out[spec.name] = value
        for cam, pose in self.extrinsics.items():
            out[EXTRINSICS_PREFIX + cam] = list(pose)
        for kind, prefix in TRANSPORT_PREFIXES.items():
            for cam, value in self.transports.get(kind, {}).items():
                out[prefix + cam] = value
        return out

    def with_transports(self, transports):
        """A copy with ``transports`` ({(camera, kind): transport}) as per-camera
        settings."""
        values = self.to_dict()
        for (cam, kind), value in transports.items():
            values[TRANSPORT_PREFIXES[kind] + cam] = value
        return Params.from_dict(values, ignored=self.ignored)


def _coerce(spec, value):
    """Check ``value`` against the spec's type; ints are accepted for doubles."""
    if value is None:
        if spec.default is None:
            return None
        raise ValueError(f'parameter {spec.name}: needs a value of type {spec.type}')
    base = spec.type.rstrip('[]')
    if spec.type.endswith('[]'):
        if isinstance(value, (str, bytes)) or not hasattr(value, '__iter__'):
            raise ValueError(f'parameter {spec.name}: expected a list ({spec.type}), got '
                             f'{value!r}')
        return [_coerce_scalar(spec, base, v) for v in value]
    return _coerce_scalar(spec, base, value)


def _coerce_scalar(spec, base, v):
    if isinstance(v, np.generic):
        v = v.item()
    ok = {
        'bool': isinstance(v, bool),
        'integer': isinstance(v, int) and not isinstance(v, bool),
        'double': isinstance(v, (int, float)) and not isinstance(v, bool),
        'string': isinstance(v, str),
    }[base]
    if not ok:
        raise ValueError(f'parameter {spec.name}: expected {spec.type}, got {v!r}')
    return float(v) if base == 'double' else v


def _check_pose7(name, value):
    try:
        vals = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f'parameter {name}: expected 7 numbers [x, y, z, qx, qy, qz, qw], '
                         f'got {value!r}') from None
    if len(vals) != 7:
        raise ValueError(f'parameter {name}: expected 7 numbers [x, y, z, qx, qy, qz, qw], '
                         f'got {len(vals)}')
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f'parameter {name}: values must be finite, got {list(vals)}')
    if math.sqrt(sum(q * q for q in vals[3:])) < 1e-6:
        raise ValueError(f'parameter {name}: quaternion (qx qy qz qw) is zero')
    return vals


# -- rclpy ------------------------------------------------------------------------------------

def _rclpy_type(type_name):
    from rcl_interfaces.msg import ParameterType
    return {
        'bool': ParameterType.PARAMETER_BOOL,
        'integer': ParameterType.PARAMETER_INTEGER,
        'double': ParameterType.PARAMETER_DOUBLE,
        'string': ParameterType.PARAMETER_STRING,
        'string[]': ParameterType.PARAMETER_STRING_ARRAY,
        'integer[]': ParameterType.PARAMETER_INTEGER_ARRAY,
        'double[]': ParameterType.PARAMETER_DOUBLE_ARRAY,
    }[type_name]


def _declare(node, name, type_name, default, description, constraints='', value_range=None,
             restart=EXTRINSICS_RESTART):
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    # Read-only unless it can change while the node runs; a read-only one says why in its
    # constraints (`ros2 param describe`), as rclpy's refusal names only the parameter.
    if restart:
        constraints = f'{constraints}; {restart}' if constraints else restart
    descriptor = ParameterDescriptor(
        name=name, description=description, additional_constraints=constraints,
        read_only=bool(restart))
    if value_range is not None and type_name == 'integer':
        descriptor.integer_range = [IntegerRange(
            from_value=value_range[0], to_value=value_range[1], step=1)]
    elif value_range is not None and type_name == 'double':
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(value_range[0]), to_value=float(value_range[1]), step=0.0)]
    if type_name.startswith('double'):
        # Doubles accept integers in a params file (slop: 1, extrinsics: [0, 0, 1, ...]), as
        # load_params_file does; Params.from_dict checks the type.
        descriptor.dynamic_typing = True
        value = default
    else:
        value = default
    return node.declare_parameter(name, value, descriptor).value


def declare_parameters(node):
    """Declare every parameter on ``node`` (with descriptors: ranges, and read-only except
    `RUNTIME_PARAMS`); return `Params`.

    Raises ValueError naming the parameter when a value is invalid.
    """
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
    values = {}
    try:
        for spec in SPECS:
            try:
                values[spec.name] = _declare(node, spec.name, spec.type, spec.default,
                                             spec.description, spec.constraints, spec.range,
                                             spec.restart)
            except InvalidParameterValueException as exc:  # out of the descriptor's range
                raise ValueError(f'parameter {spec.name}: {exc}') from None
        cameras = _coerce(_SPEC_BY_NAME['cameras'], values['cameras'])
        for cam in cameras:
            name = EXTRINSICS_PREFIX + cam
            values[name] = _declare(node, name, 'double[]', None, EXTRINSICS_DESCRIPTION,
                                    '7 numbers: x y z qx qy qz qw')
            for kind, prefix in TRANSPORT_PREFIXES.items():
                values[prefix + cam] = _declare(
                    node, prefix + cam, 'string', '', TRANSPORT_DESCRIPTIONS[kind],
                    ' | '.join(TRANSPORTS[kind]) + ' | empty', restart=_SUBSCRIPTIONS)
    except InvalidParameterTypeException as exc:
        raise ValueError(f'parameter {exc.parameter.name}: {exc}') from None
    # Overrides of per-camera settings for cameras not listed would be silently unused:
    # refuse them.
    overrides = getattr(node, '_parameter_overrides', {}) or {}
    for name in overrides:
        if name.startswith(PER_CAMERA_PREFIXES) and name not in values:
            values[name] = None
    return Params.from_dict({k: (_plain(v) if v is not None else None)
                             for k, v in values.items()})


def _plain(value):
    # rclpy hands arrays back as array.array / numpy; make them plain lists.
    if isinstance(value, (str, bytes, bool, int, float)):
        return value
    return list(value)


# -- params files -----------------------------------------------------------------------------

def load_params_file(path, node_name=NODE_NAME, namespace=''):
    """Read a ROS 2 params file (``--ros-args --params-file``) into `Params`.

    Sections that apply to the node are merged in the order ROS applies them: ``/**`` first,
    then ``/**/<node>``, ``<node>``, ``/<node>`` and ``<namespace>/<node>``. Nested dicts
    under ``ros__parameters`` are flattened with dots, as rclpy does.
    """
    import yaml
    with open(path) as f:
        try:
            doc = yaml.safe_load(f)
        except yaml.YAMLError as exc:
            raise ValueError(f'{path}: not valid YAML: {exc}') from None
    return params_from_yaml_dict(doc, node_name, namespace, source=str(path))


def params_from_yaml_dict(doc, node_name=NODE_NAME, namespace='', source='params'):
    if not isinstance(doc, dict):
        raise ValueError(f'{source}: expected a mapping of node names to ros__parameters')
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    keys = ['/**', f'/**/{node_name}', node_name, f'/{node_name}']
    if ns:
        keys += [f'{ns}/{node_name}', f'{ns[1:]}/{node_name}']
    flat = {}
    found = False
    for key in keys:
        section = doc.get(key)
        if section is None:
            continue
        if not isinstance(section, dict) or 'ros__parameters' not in section:
            raise ValueError(f'{source}: section {key!r} has no ros__parameters')
        found = True
        _flatten(section['ros__parameters'] or {}, '', flat)
    if not found:
        raise ValueError(f'{source}: no section for {node_name!r} (expected one of {keys})')
    ours, ignored = {}, []
    for name, value in flat.items():
        if name in _SPEC_BY_NAME or name.startswith(PER_CAMERA_PREFIXES):
            ours[name] = value
        elif name in _ROS_PARAMS or name.startswith('qos_overrides.'):
            continue
        else:
            ignored.append(name)
    return Params.from_dict(ours, ignored=sorted(ignored))


def _flatten(d, prefix, out):
    for k, v in d.items():
        name = f'{prefix}{k}'
        if isinstance(v, dict):
            _flatten(v, name + '.', out)
        else:
            out[name] = v
