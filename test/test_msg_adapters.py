"""msg_adapters: images, camera infos, poses, tokens, stamps and message classes,
on rclpy and rosbags message objects alike."""

import array
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore

import msg_adapters as ma
from msg_adapters import MessageFormatError

TS = get_typestore(Stores.ROS2_JAZZY)
FAMILIES = ('rclpy', 'rosbags')


def cls_of(fam, msgtype):
    if fam == 'rosbags':
        return TS.types[msgtype]
    return ma.msg_class(None, msgtype)


def canonical_cdr(msg, msgtype):
    """CDR bytes with zeroed alignment padding.

    Fast-CDR (rclpy's serializer) leaves alignment padding uninitialised, so raw
    bytes differ run to run; rosbags parses every field and re-serialises with zeros.
    """
    if ma.family(msg) == 'rclpy':
        raw = serialize_message(msg)
    else:
        raw = bytes(TS.serialize_cdr(msg, msgtype))
    return bytes(TS.serialize_cdr(TS.deserialize_cdr(raw, msgtype), msgtype))


def image_msg(fam, arr_bytes, h, w, step, encoding, big=False):
    Image = cls_of(fam, 'sensor_msgs/msg/Image')
    header = ma.make_header(0, 'cam', Image)
    data = (array.array('B', arr_bytes) if fam == 'rclpy'
            else np.frombuffer(arr_bytes, np.uint8).copy())
    return Image(header=header, height=h, width=w, encoding=encoding,
                 is_bigendian=int(big), step=step, data=data)


def padded_bytes(arr, pad):
    """Rows of ``arr`` followed by ``pad`` junk bytes each: an independent writer."""
    return b''.join(arr[r].tobytes() + b'\xa5' * pad for r in range(arr.shape[0]))


def random_image(encoding, h=5, w=7, seed=0):
    dtype, ch, _ = ma.encoding_info(encoding)
    rng = np.random.default_rng(seed)
    shape = (h, w) if ch == 1 else (h, w, ch)
    if dtype.kind == 'f':
        return rng.normal(size=shape).astype(dtype)
    info = np.iinfo(dtype)
    return rng.integers(info.min, info.max, size=shape, endpoint=True, dtype=dtype)


# ---- images ---------------------------------------------------------------------

@pytest.mark.parametrize('fam', FAMILIES)
@pytest.mark.parametrize('encoding', ma.ENCODINGS)
def test_image_round_trip_every_encoding(fam, encoding):
    arr = random_image(encoding)
    msg = ma.numpy_to_image(arr, encoding, cls=cls_of(fam, 'sensor_msgs/msg/Image'))
    dtype, ch, _ = ma.encoding_info(encoding)
    assert msg.step == 7 * dtype.itemsize * ch
    assert (msg.height, msg.width, msg.encoding) == (5, 7, encoding)
    assert bytes(msg.data) == arr.tobytes()
    back = ma.image_to_numpy(msg)
    assert back.dtype == dtype and back.shape == arr.shape
    np.testing.assert_array_equal(back, arr)


@pytest.mark.parametrize('fam', FAMILIES)
@pytest.mark.parametrize('encoding', ma.ENCODINGS)
def test_image_row_padding_is_skipped(fam, encoding):
    arr = random_image(encoding, h=4, w=9, seed=1)
    pad = 3
    row = arr[0].nbytes
    msg = image_msg(fam, padded_bytes(arr, pad), 4, 9, row + pad, encoding)
    np.testing.assert_array_equal(ma.image_to_numpy(msg), arr)


@pytest.mark.parametrize('fam', FAMILIES)
@pytest.mark.parametrize('encoding', ['mono16', '16UC1', '16SC1', '32SC1', '32FC1', '64FC1', 'rgb16'])
def test_image_big_endian_input(fam, encoding):
    arr = random_image(encoding, seed=2)
    big = arr.astype(arr.dtype.newbyteorder('>'))
    msg = image_msg(fam, padded_bytes(big, 2), 5, 7, arr[0].nbytes + 2, encoding, big=True)
    out = ma.image_to_numpy(msg)
    assert out.dtype.isnative
    np.testing.assert_array_equal(out, arr)


@pytest.mark.parametrize('fam', FAMILIES)
def test_image_to_numpy_is_a_view_of_the_message(fam):
    arr = random_image('rgb8')
    msg = ma.numpy_to_image(arr, 'rgb8', cls=cls_of(fam, 'sensor_msgs/msg/Image'))
    view = ma.image_to_numpy(msg)
    msg.data[0] = (int(msg.data[0]) + 1) % 256
    assert view[0, 0, 0] == msg.data[0]
    assert ma.image_to_rgb(msg) is not None and np.shares_memory(ma.image_to_rgb(msg), view)


def expected_rgb(arr, encoding):
    a = arr if arr.dtype == np.uint8 else (arr >> 8).astype(np.uint8)
    if a.ndim == 2:
        return np.stack([a, a, a], axis=-1)
    order = {'rgb': [0, 1, 2], 'bgr': [2, 1, 0]}
    key = 'bgr' if encoding.startswith('bgr') else 'rgb'
    return a[..., order[key]]


@pytest.mark.parametrize('fam', FAMILIES)
@pytest.mark.parametrize('encoding', ['rgb8', 'bgr8', 'rgba8', 'bgra8', 'mono8', 'mono16', '8UC1',
                                      '8UC3', 'rgb16', 'bgr16', 'rgba16', 'bgra16'])
def test_image_to_rgb(fam, encoding):
    arr = random_image(encoding, h=6, w=11, seed=3)
    msg = image_msg(fam, padded_bytes(arr, 5), 6, 11, arr[0].nbytes + 5, encoding)
    rgb = ma.image_to_rgb(msg)
    assert rgb.dtype == np.uint8 and rgb.shape == (6, 11, 3)
    np.testing.assert_array_equal(rgb, expected_rgb(arr, encoding))


def test_image_to_rgb_mono16_scaling():
    arr = np.array([[0, 255, 256, 65535]], np.uint16)
    msg = ma.numpy_to_image(arr, 'mono16')
    np.testing.assert_array_equal(ma.image_to_rgb(msg)[0, :, 0], [0, 0, 1, 255])


@pytest.mark.parametrize('fam', FAMILIES)
def test_depth_to_metres_16uc1(fam):
    mm = np.array([[0, 1, 1000], [65535, 250, 0]], np.uint16)
    msg = ma.numpy_to_image(mm, '16UC1', cls=cls_of(fam, 'sensor_msgs/msg/Image'))
    m = ma.depth_to_metres(msg)
    assert m.dtype == np.float32
    expect = mm.astype(np.float32) * np.float32(0.001)
    expect[mm == 0] = np.nan
    np.testing.assert_array_equal(m, expect)
    assert m[0, 2] == np.float32(1.0)


@pytest.mark.parametrize('fam', FAMILIES)
def test_depth_to_metres_32fc1(fam):
    d = np.array([[np.nan, np.inf, -np.inf, -1.0, 0.0, 0.5, 12.25]], np.float32)
    msg = ma.numpy_to_image(d, '32FC1', cls=cls_of(fam, 'sensor_msgs/msg/Image'))
    m = ma.depth_to_metres(msg)
    assert np.isnan(m[0, :5]).all()
    np.testing.assert_array_equal(m[0, 5:], [0.5, 12.25])
    assert not np.isnan(d[0, 1])  # the message itself is untouched


def test_depth_to_metres_big_endian_32fc1():
    d = np.array([[1.5, np.nan], [0.25, 3.0]], np.float32)
    msg = image_msg('rclpy', d.astype('>f4').tobytes(), 2, 2, 8, '32FC1', big=True)
    np.testing.assert_array_equal(ma.depth_to_metres(msg), d)


@pytest.mark.parametrize('fam', FAMILIES)
def test_malformed_images_raise(fam):
    ok = random_image('rgb8', h=4, w=5)
    row = ok[0].nbytes
    with pytest.raises(MessageFormatError, match=r'step is 14, expected >= width \* 3 = 15'):
        ma.image_to_numpy(image_msg(fam, ok.tobytes()[:56], 4, 5, 14, 'rgb8'))
    with pytest.raises(MessageFormatError, match=r'data has 59 bytes, expected step \* height = 60'):
        ma.image_to_numpy(image_msg(fam, ok.tobytes()[:-1], 4, 5, row, 'rgb8'))
    with pytest.raises(MessageFormatError, match=r"encoding is 'yuv9'"):
        ma.image_to_numpy(image_msg(fam, ok.tobytes(), 4, 5, row, 'yuv9'))
    with pytest.raises(MessageFormatError, match='expected 16UC1 .* or 32FC1'):
        ma.depth_to_metres(image_msg(fam, ok.tobytes(), 4, 5, row, 'rgb8'))
    depth = np.ones((4, 5), np.float32)
    with pytest.raises(MessageFormatError, match='colour or mono'):
        ma.image_to_rgb(image_msg(fam, depth.tobytes(), 4, 5, 20, '32FC1'))


def test_numpy_to_image_rejects_bad_arrays():
    with pytest.raises(ValueError, match='dtype is float64, expected float32'):
        ma.numpy_to_image(np.zeros((2, 2)), '32FC1')
    with pytest.raises(ValueError, match=r'expected \(H,W,3\)'):
        ma.numpy_to_image(np.zeros((2, 2, 4), np.uint8), 'rgb8')
    with pytest.raises(ValueError, match='encoding'):
        ma.numpy_to_image(np.zeros((2, 2), np.uint8), 'nope')
    with pytest.raises(TypeError, match='expected sensor_msgs/msg/Image'):
        ma.numpy_to_image(np.zeros((2, 2), np.uint8), 'mono8', cls=TS.types['sensor_msgs/msg/CameraInfo'])


@pytest.mark.parametrize('encoding', ['rgb8', 'mono16', '32FC1', '8UC3'])
def test_rclpy_and_rosbags_images_serialise_identically(encoding):
    arr = random_image(encoding, h=3, w=5, seed=4)
    stamp = 1_700_000_000_123_456_789
    msgs = {fam: ma.numpy_to_image(arr, encoding,
                                   header=ma.make_header(stamp, 'camera_optical',
                                                         cls_of(fam, 'std_msgs/msg/Header')),
                                   cls=cls_of(fam, 'sensor_msgs/msg/Image'))
            for fam in FAMILIES}
    t = 'sensor_msgs/msg/Image'
    assert canonical_cdr(msgs['rclpy'], t) == canonical_cdr(msgs['rosbags'], t)
    # and each family reads the other's bytes back to the same array
    from_rosbags = deserialize_message(bytes(TS.serialize_cdr(msgs['rosbags'], t)),
                                       cls_of('rclpy', t))
    from_rclpy = TS.deserialize_cdr(serialize_message(msgs['rclpy']), t)
    for m in (from_rosbags, from_rclpy):
        np.testing.assert_array_equal(ma.image_to_numpy(m), arr)
        assert ma.stamp_to_ns(m.header.stamp) == stamp


def test_header_of_other_family_is_converted():
    h = ma.make_header(5_000_000_001, 'cam', TS.types['std_msgs/msg/Header'])
    msg = ma.numpy_to_image(np.zeros((1, 1), np.uint8), 'mono8', header=h)  # rclpy Image
    assert type(msg.header).__module__.startswith('std_msgs.msg')
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (5, 1, 'cam')
    serialize_message(msg)


# ---- camera info ----------------------------------------------------------------

K = np.array([[525.0, 0.0, 319.5], [0.0, 520.0, 239.5], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize('fam', FAMILIES)
def test_camera_info_round_trip(fam):
    D = [0.1, -0.2, 0.001, 0.002, 0.05]
    msg = ma.intrinsics_to_camera_info(K, 640, 480, cls=cls_of(fam, 'sensor_msgs/msg/CameraInfo'), D=D)
    K2, w, h, model, D2 = ma.camera_info_to_intrinsics(msg, image_size=(640, 480))
    np.testing.assert_array_equal(K2, K)
    assert (w, h, model) == (640, 480, 'plumb_bob')
    np.testing.assert_array_equal(D2, D)
    assert ma.camera_info_to_projection(msg) == (525.0, 520.0, 319.5, 239.5)


def test_camera_info_families_serialise_identically():
    t = 'sensor_msgs/msg/CameraInfo'
    msgs = [ma.intrinsics_to_camera_info(K, 640, 480, header=ma.make_header(7, 'c', cls_of(f, t)),
                                         cls=cls_of(f, t)) for f in FAMILIES]
    assert canonical_cdr(msgs[0], t) == canonical_cdr(msgs[1], t)


def camera_info(fam, **kw):
    msg = ma.intrinsics_to_camera_info(K, 640, 480, cls=cls_of(fam, 'sensor_msgs/msg/CameraInfo'))
    for k, v in kw.items():
        if k == 'roi':
            for rk, rv in zip(('x_offset', 'y_offset', 'width', 'height'), v):
                setattr(msg.roi, rk, rv)
        else:
            setattr(msg, k, v)
    return msg


@pytest.mark.parametrize('fam', FAMILIES)
def test_camera_info_binning_and_roi(fam):
    P = np.hstack([K, [[-30.0], [0.0], [0.0]]])
    msg = camera_info(fam, binning_x=2, binning_y=4, roi=(100, 40, 400, 320),
                      p=P.reshape(-1).copy())
    K2, w, h, _, _ = ma.camera_info_to_intrinsics(msg)
    assert (w, h) == (200, 80)
    np.testing.assert_allclose(K2, [[525.0 / 2, 0, (319.5 - 100) / 2],
                                    [0, 520.0 / 4, (239.5 - 40) / 4], [0, 0, 1]], rtol=0, atol=1e-12)
    fx, fy, cx, cy = ma.camera_info_to_projection(msg, image_size=(200, 80))
    assert (fx, fy, cx, cy) == pytest.approx((262.5, 130.0, 109.75, 49.875), abs=1e-12)
    # binning 0 means 1, all-zero ROI means the full image
    K3, w3, h3, _, _ = ma.camera_info_to_intrinsics(camera_info(fam, binning_x=0, binning_y=1))
    np.testing.assert_array_equal(K3, K)
    assert (w3, h3) == (640, 480)


@pytest.mark.parametrize('fam', FAMILIES)
def test_malformed_camera_info_raises(fam):
    with pytest.raises(MessageFormatError, match='fx=0.0, fy=0.0, expected fx > 0'):
        ma.camera_info_to_intrinsics(camera_info(fam, k=np.zeros(9)))
    bad = K.copy()
    bad[0, 2] = np.nan
    with pytest.raises(MessageFormatError, match='CameraInfo.k has NaN'):
        ma.camera_info_to_intrinsics(camera_info(fam, k=bad.reshape(-1)))
    with pytest.raises(MessageFormatError, match='CameraInfo.p has NaN'):
        ma.camera_info_to_projection(camera_info(fam, p=np.full(12, np.nan)))
    with pytest.raises(MessageFormatError, match='640 x 480 .* expected the image size 320 x 240'):
        ma.camera_info_to_intrinsics(camera_info(fam), image_size=(320, 240))
    with pytest.raises(MessageFormatError, match='roi'):
        ma.camera_info_to_intrinsics(camera_info(fam, roi=(600, 0, 100, 100)))
    with pytest.raises(MessageFormatError, match='width x height is 0 x 0'):
        ma.camera_info_to_intrinsics(camera_info(fam, width=0, height=0))
    if fam == 'rosbags':  # rclpy's fixed-size k cannot even hold 8 values
        with pytest.raises(MessageFormatError, match='CameraInfo.k has 8 values, expected 9'):
            ma.camera_info_to_intrinsics(camera_info(fam, k=np.ones(8)))


def test_intrinsics_to_camera_info_rejects_bad_k():
    with pytest.raises(ValueError, match='fx, fy > 0'):
        ma.intrinsics_to_camera_info(np.zeros((3, 3)), 640, 480)
    with pytest.raises(ValueError, match='expected > 0'):
        ma.intrinsics_to_camera_info(K, 0, 480)


# ---- poses ----------------------------------------------------------------------

def random_transform(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    T = np.eye(4)
    T[:3, :3] = ma.quaternion_to_rotation(q)
    T[:3, 3] = rng.normal(size=3) * 3
    return T


KINDS = ['geometry_msgs/msg/Pose', 'geometry_msgs/msg/PoseStamped',
         'geometry_msgs/msg/Transform', 'geometry_msgs/msg/TransformStamped']


def quaternion_of(msg):
    for path in ('orientation', 'rotation', 'pose.orientation', 'transform.rotation'):
        obj = msg
        for name in path.split('.'):
            obj = getattr(obj, name, None)
        if obj is not None:
            return obj
    raise AssertionError(msg)


@pytest.mark.parametrize('fam', FAMILIES)
@pytest.mark.parametrize('kind', KINDS)
def test_pose_round_trip(fam, kind):
    rng = np.random.default_rng(5)
    cls = cls_of(fam, kind)
    flips = [np.diag([1.0, -1, -1, 1]), np.diag([-1.0, 1, -1, 1]), np.diag([-1.0, -1, 1, 1])]
    for T in [random_transform(rng) for _ in range(50)] + flips:
        msg = ma.matrix_to_pose(T, cls=cls, header=ma.make_header(3, 'world', cls))
        assert ma.msgtype_of(msg) == kind
        np.testing.assert_allclose(ma.pose_to_matrix(msg), T, rtol=0, atol=1e-9)
        q = quaternion_of(msg)
        assert math.isclose(math.hypot(q.x, q.y, q.z, q.w), 1.0, abs_tol=1e-12) and q.w >= 0


def test_pose_is_right_handed():
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # +90 deg about z: x -> y
    msg = ma.matrix_to_pose(T)
    s = math.sqrt(0.5)
    assert (msg.orientation.x, msg.orientation.y) == (0.0, 0.0)
    assert msg.orientation.z == pytest.approx(s) and msg.orientation.w == pytest.approx(s)


@pytest.mark.parametrize('fam', FAMILIES)
def test_pose_to_matrix_normalises_and_rejects(fam):
    Pose = cls_of(fam, 'geometry_msgs/msg/Pose')
    msg = ma.matrix_to_pose(np.eye(4), cls=Pose)
    msg.orientation.z, msg.orientation.w = 2.0, 2.0
    R = ma.pose_to_matrix(msg)[:3, :3]
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    msg.orientation.z = msg.orientation.w = 0.0
    with pytest.raises(MessageFormatError, match='orientation is .* expected a finite non-zero'):
        ma.pose_to_matrix(msg)
    with pytest.raises(ValueError, match='right-handed rotation'):
        ma.matrix_to_pose(np.diag([1.0, 1, -1, 1]), cls=Pose)
    with pytest.raises(TypeError, match='expected one of'):
        ma.matrix_to_pose(np.eye(4), cls=cls_of(fam, 'sensor_msgs/msg/Image'))


def test_pose_families_serialise_identically():
    T = random_transform(np.random.default_rng(6))
    t = 'geometry_msgs/msg/TransformStamped'
    msgs = [ma.matrix_to_pose(T, cls=cls_of(f, t), header=ma.make_header(9, 'world', cls_of(f, t)),
                              child_frame_id='cam') for f in FAMILIES]
    assert canonical_cdr(msgs[0], t) == canonical_cdr(msgs[1], t)


# ---- tokens ---------------------------------------------------------------------

@pytest.mark.parametrize('fam', FAMILIES)
def test_tokens_round_trip_zero_copy(fam):
    tokens = np.random.default_rng(7).normal(size=(2, 12, 8)).astype(np.float32)
    cls = cls_of(fam, 'sensor_msgs/msg/PointCloud2')
    msg = ma.tokens_to_msg(tokens, header=ma.make_header(11, 'world', cls), cls=cls)
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (2, 12, 32, 384)
    [f] = msg.fields
    assert (f.name, f.offset, f.datatype, f.count) == ('token', 0, 7, 8)
    assert msg.header.frame_id == 'world' and msg.is_dense
    out = ma.tokens_from_msg(msg)
    assert out.dtype == np.float32 and out.shape == (2, 12, 8)
    np.testing.assert_array_equal(out, tokens)
    assert np.shares_memory(out, ma.as_uint8(msg.data))
    # through the wire, both ways
    t = 'sensor_msgs/msg/PointCloud2'
    if fam == 'rclpy':
        wire = TS.deserialize_cdr(serialize_message(msg), t)
    else:
        wire = deserialize_message(bytes(TS.serialize_cdr(msg, t)), cls_of('rclpy', t))
    np.testing.assert_array_equal(ma.tokens_from_msg(wire), tokens)


@pytest.mark.parametrize('fam', FAMILIES)
def test_tokens_contract_violations(fam):
    cls = cls_of(fam, 'sensor_msgs/msg/PointCloud2')
    PointField = cls_of(fam, 'sensor_msgs/msg/PointField')
    tokens = np.ones((1, 3, 4), np.float32)

    def broken(**kw):
        msg = ma.tokens_to_msg(tokens, cls=cls)
        for k, v in kw.items():
            setattr(msg, k, v)
        return msg

    def field(name='token', offset=0, datatype=7, count=4):
        return PointField(name=name, offset=offset, datatype=datatype, count=count)

    cases = [
        (dict(fields=[field(), field('x')]), 'expected exactly one'),
        (dict(fields=[field('rgb')]), "name is 'rgb'"),
        (dict(fields=[field(datatype=8)]), r'datatype is 8, expected FLOAT32 \(7\)'),
        (dict(fields=[field(offset=4)]), 'offset is 4, expected 0'),
        (dict(fields=[field(count=3)]), 'point_step is 16, expected 4 \\* count = 12'),
        (dict(row_step=40), 'row_step is 40, expected point_step \\* width = 48'),
        (dict(height=2), r'data has 48 bytes, expected row_step \* height = 96'),
    ]
    for kw, match in cases:
        with pytest.raises(MessageFormatError, match=match):
            ma.tokens_from_msg(broken(**kw))
    with pytest.raises(ValueError, match='expected \\(views, tokens, channels\\)'):
        ma.tokens_to_msg(np.ones((3, 4), np.float32))
    with pytest.raises(ValueError, match='expected float32'):
        ma.tokens_to_msg(np.ones((1, 3, 4), np.int32))


# ---- stamps, headers, classes ---------------------------------------------------

@pytest.mark.parametrize('fam', FAMILIES)
@pytest.mark.parametrize('ns', [0, 1, 999_999_999, 1_000_000_000, 1_700_000_000_999_999_999, -1,
                                -1_500_000_000])
def test_stamp_round_trip(fam, ns):
    t = ma.ns_to_stamp(ns, cls_of(fam, 'sensor_msgs/msg/Image'))
    assert 0 <= t.nanosec < 1_000_000_000
    assert ma.stamp_to_ns(t) == ns
    assert ma.stamp_to_ns(ma.make_header(ns, 'f', cls_of(fam, 'std_msgs/msg/Header'))) == ns


def test_nested_classes_come_from_the_target_family():
    Image = TS.types['sensor_msgs/msg/Image']
    assert ma.msg_class(Image, 'std_msgs/msg/Header') is TS.types['std_msgs/msg/Header']
    assert ma.msg_class(Image, 'builtin_interfaces/Time') is TS.types['builtin_interfaces/msg/Time']
    assert ma.msg_class(TS, 'sensor_msgs/msg/PointField') is TS.types['sensor_msgs/msg/PointField']
    assert ma.classes_like(Image)['geometry_msgs/msg/Pose'] is TS.types['geometry_msgs/msg/Pose']
    from sensor_msgs.msg import Image as RImage
    from std_msgs.msg import Header
    assert ma.msg_class(RImage, 'std_msgs/msg/Header') is Header
    assert ma.msg_class(None, 'std_msgs/Header') is Header
    assert ma.family(RImage()) == 'rclpy' and ma.family(Image) == 'rosbags' and ma.family(TS) == 'rosbags'
    # a Typestore may stand in for the class
    msg = ma.numpy_to_image(np.zeros((1, 2), np.uint8), 'mono8', cls=TS)
    assert type(msg) is Image


def test_importing_msg_adapters_imports_no_ros():
    code = ('import sys, msg_adapters; '
            'bad = [m for m in ("rclpy", "sensor_msgs", "rosbags") if m in sys.modules]; '
            'assert not bad, bad')
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    subprocess.run([sys.executable, '-c', code], check=True, cwd=root)
