"""msg_adapters.compressed: image_transport's compressed (jpeg, png) and compressedDepth
(png) CompressedImages decode to the arrays the raw adapters give, for rclpy and rosbags
messages alike; corrupt payloads raise MessageFormatError naming what is wrong."""

import struct

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore

import msg_adapters as ma
from msg_adapters import MessageFormatError

TS = get_typestore(Stores.ROS2_JAZZY)
FAMILIES = ('rclpy', 'rosbags')
H, W = 60, 80


def target(fam):
    return None if fam == 'rclpy' else TS


def over_the_wire(msg):
    """The message after serialising and deserialising it as its family does."""
    if ma.family(msg) == 'rclpy':
        return deserialize_message(serialize_message(msg), type(msg))
    cdr = TS.serialize_cdr(msg, 'sensor_msgs/msg/CompressedImage')
    return TS.deserialize_cdr(cdr, 'sensor_msgs/msg/CompressedImage')


def smooth_rgb():
    """A photo-like image (smooth gradients and an edge): what jpeg is made for."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    r = 128 + 100 * np.sin(x / 9.0)
    g = 128 + 100 * np.cos(y / 7.0)
    b = np.where(x + y > 70, 200, 40)
    return np.stack([r, g, b], -1).clip(0, 255).astype(np.uint8)


def depth_m():
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    d = (0.4 + 0.05 * x + 0.02 * y).astype(np.float32)   # 0.4 .. 5.5 m
    d[5:9, 10:20] = np.nan                                 # a hole
    return d


@pytest.mark.parametrize('fam', FAMILIES)
def test_png_round_trip_is_exact(fam):
    rgb = np.random.default_rng(1).integers(0, 256, (H, W, 3), dtype=np.uint8)
    msg = over_the_wire(ma.numpy_to_compressed_image(
        rgb, 'rgb8', 'png', header=ma.make_header(5, 'cam'), cls=target(fam)))
    assert msg.format == 'rgb8; png compressed bgr8'
    out = ma.compressed_to_rgb(msg)
    assert out.dtype == np.uint8 and out.shape == (H, W, 3)
    np.testing.assert_array_equal(out, rgb)
    raw = ma.numpy_to_image(rgb, 'rgb8')
    np.testing.assert_array_equal(out, ma.image_to_rgb(raw))


@pytest.mark.parametrize('fam', FAMILIES)
def test_jpeg_round_trip_within_jpeg_tolerance(fam):
    rgb = smooth_rgb()
    msg = over_the_wire(ma.numpy_to_compressed_image(rgb, 'rgb8', 'jpeg', quality=95,
                                                     cls=target(fam)))
    assert msg.format == 'rgb8; jpeg compressed bgr8'
    out = ma.compressed_to_rgb(msg)
    assert out.shape == (H, W, 3)
    err = np.abs(out.astype(int) - rgb.astype(int))
    # quality 95: a few levels on the gradients; more only along the sharp edge, where
    # jpeg's halved chroma resolution blurs it
    assert err.mean() < 3.0 and np.percentile(err, 95) < 10, (err.mean(), err.max())
    # channel order kept (a swap would be off by ~100 levels)
    assert np.abs(out[..., 2].astype(int) - rgb[..., 2]).mean() < 6


def test_bgr8_and_mono8_inputs():
    rgb = smooth_rgb()
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    out = ma.compressed_to_rgb(ma.numpy_to_compressed_image(bgr, 'bgr8', 'png'))
    np.testing.assert_array_equal(out, rgb)
    grey = rgb[..., 0].copy()
    msg = ma.numpy_to_compressed_image(grey, 'mono8', 'png')
    assert msg.format == 'mono8; png compressed mono8'
    np.testing.assert_array_equal(ma.compressed_to_rgb(msg), np.repeat(grey[..., None], 3, 2))


def test_plain_format_strings_are_read():
    """Older publishers write just 'jpeg' / 'png'."""
    rgb = smooth_rgb()
    msg = ma.numpy_to_compressed_image(rgb, 'rgb8', 'png')
    msg.format = 'png'
    np.testing.assert_array_equal(ma.compressed_to_rgb(msg), rgb)


@pytest.mark.parametrize('fam', FAMILIES)
def test_compressed_depth_16uc1_is_exact(fam):
    mm = np.nan_to_num(depth_m() * 1000).round().astype(np.uint16)
    msg = over_the_wire(ma.numpy_to_compressed_depth(mm, '16UC1', cls=target(fam)))
    assert msg.format == '16UC1; compressedDepth png'
    data = bytes(msg.data)
    fmt, _, _ = struct.unpack('<iff', data[:12])
    assert fmt == 0 and data[12:20] == b'\x89PNG\r\n\x1a\n'   # header, then the PNG
    out = ma.compressed_depth_to_numpy(msg)
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, mm)
    raw = ma.numpy_to_image(mm, '16UC1')
    np.testing.assert_array_equal(ma.compressed_depth_to_metres(msg), ma.depth_to_metres(raw))


@pytest.mark.parametrize('fam', FAMILIES)
def test_compressed_depth_32fc1_within_quantisation(fam):
    d = depth_m()
    msg = over_the_wire(ma.numpy_to_compressed_depth(d, '32FC1', cls=target(fam)))
    assert msg.format == '32FC1; compressedDepth png'
    _, qa, qb = struct.unpack('<iff', bytes(msg.data)[:12])
    assert qa == pytest.approx(100 * 101) and qb == pytest.approx(1 - qa / 10.0)
    out = ma.compressed_depth_to_metres(msg)
    assert out.dtype == np.float32 and out.shape == (H, W)
    valid = np.isfinite(d)
    np.testing.assert_array_equal(np.isfinite(out), valid)   # holes stay holes
    # one step of inverse depth: d^2 / depthQuantA (0.3 mm at 1.75 m, 3 mm at 5.5 m)
    step = d[valid] ** 2 / qa
    err = out[valid] - d[valid]
    assert np.all(err >= -1e-5) and np.all(err <= step * 1.01 + 1e-5), err.max()
    raw = ma.compressed_depth_to_numpy(msg)
    np.testing.assert_array_equal(np.isnan(raw), ~valid)


def test_compressed_depth_32fc1_range_limits():
    d = np.array([[0.5, 12.0, -1.0, 0.0]], np.float32)   # beyond depth_max, negative, zero
    out = ma.compressed_depth_to_metres(ma.numpy_to_compressed_depth(d, '32FC1'))
    assert abs(out[0, 0] - 0.5) < 1e-3 and np.isnan(out[0, 1:]).all()


def test_old_compressed_depth_format_spellings():
    mm = np.full((4, 4), 1234, np.uint16)
    msg = ma.numpy_to_compressed_depth(mm, '16UC1')
    for fmt in ('16UC1; compressedDepth', '16UC1'):
        msg.format = fmt
        np.testing.assert_array_equal(ma.compressed_depth_to_numpy(msg), mm)


# -- corrupt payloads -------------------------------------------------------------------------

def corrupt(msg, data):
    msg.data = np.frombuffer(data, np.uint8).copy() if ma.family(msg) == 'rosbags' else \
        list(data)
    return msg


@pytest.mark.parametrize('fam', FAMILIES)
@pytest.mark.parametrize('payload, words', [
    (b'', 'is empty'),
    (b'\xff\xd8\xff\xe0 not really a jpeg', 'not a decodable jpeg'),
    (bytes(range(256)) * 4, 'not a decodable jpeg'),
])
def test_corrupt_compressed_image(fam, payload, words):
    msg = ma.numpy_to_compressed_image(smooth_rgb(), 'rgb8', 'jpeg', cls=target(fam))
    with pytest.raises(MessageFormatError, match=words) as info:
        ma.compressed_to_rgb(corrupt(msg, payload))
    assert 'CompressedImage.data' in str(info.value)


def test_truncated_png_image():
    msg = ma.numpy_to_compressed_image(smooth_rgb(), 'rgb8', 'png')
    data = bytes(msg.data)
    with pytest.raises(MessageFormatError, match='not a decodable png'):
        ma.compressed_to_rgb(corrupt(msg, data[:len(data) // 2]))


@pytest.mark.parametrize('fmt, words', [
    ('bmp', 'expected jpeg or png'),
    ('16UC1; compressedDepth png', 'compressedDepth depth image'),
])
def test_compressed_image_wrong_format(fmt, words):
    msg = ma.numpy_to_compressed_image(smooth_rgb(), 'rgb8', 'png')
    msg.format = fmt
    with pytest.raises(MessageFormatError, match=words):
        ma.compressed_to_rgb(msg)


@pytest.mark.parametrize('fam', FAMILIES)
def test_corrupt_compressed_depth(fam):
    msg = ma.numpy_to_compressed_depth(depth_m(), '32FC1', cls=target(fam))
    data = bytes(msg.data)
    with pytest.raises(MessageFormatError, match='12-byte compressedDepth header'):
        ma.compressed_depth_to_numpy(corrupt(msg, data[:12]))
    with pytest.raises(MessageFormatError, match='after the 12-byte header'):
        ma.compressed_depth_to_numpy(corrupt(msg, data[:12] + b'garbage' * 20))
    with pytest.raises(MessageFormatError, match='after the 12-byte header'):
        ma.compressed_depth_to_numpy(corrupt(msg, data[:len(data) // 2]))
    bad_quant = struct.pack('<iff', 0, float('nan'), 0.0) + data[12:]
    with pytest.raises(MessageFormatError, match='depthQuantA nan'):
        ma.compressed_depth_to_numpy(corrupt(msg, bad_quant))


def test_compressed_depth_needs_a_16_bit_png():
    img = ma.numpy_to_compressed_image(smooth_rgb(), 'rgb8', 'png')   # an 8-bit colour PNG
    msg = ma.numpy_to_compressed_depth(np.ones((4, 4), np.uint16), '16UC1')
    msg.data = list(struct.pack('<iff', 0, 0.0, 0.0) + bytes(img.data))
    with pytest.raises(MessageFormatError, match='expected 16-bit single channel'):
        ma.compressed_depth_to_numpy(msg)


@pytest.mark.parametrize('fmt, words', [
    ('16UC1; compressedDepth rvl', 'rvl compression is not supported'),
    ('8UC1; compressedDepth png', "depth encoding '8UC1'"),
    ('16UC1; jpeg compressed', 'expected "16UC1; compressedDepth png"'),
])
def test_compressed_depth_wrong_format(fmt, words):
    msg = ma.numpy_to_compressed_depth(np.ones((4, 4), np.uint16), '16UC1')
    msg.format = fmt
    with pytest.raises(MessageFormatError, match=words):
        ma.compressed_depth_to_metres(msg)


def test_encoders_refuse_bad_arrays():
    with pytest.raises(ValueError, match='expected uint8'):
        ma.numpy_to_compressed_image(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError, match='expected float32'):
        ma.numpy_to_compressed_depth(np.zeros((4, 4), np.float64), '32FC1')
    with pytest.raises(ValueError, match='expected 16UC1 or 32FC1'):
        ma.numpy_to_compressed_depth(np.zeros((4, 4), np.uint16), 'mono16')
