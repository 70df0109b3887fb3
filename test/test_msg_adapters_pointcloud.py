"""msg_adapters: PointCloud2 writing/reading and depth_image_proc-identical clouds,
checked with independent readers/writers (struct) and both message families."""

import struct

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

import msg_adapters as ma
from msg_adapters import MessageFormatError
from test_msg_adapters import FAMILIES, TS, canonical_cdr, cls_of, image_msg

PC2 = 'sensor_msgs/msg/PointCloud2'


def unpack_xyzrgb(msg):
    """Independent reader: struct.unpack per point of a little-endian x y z _ rgb cloud."""
    data = bytes(msg.data)
    out = []
    for i in range(msg.height * msg.width):
        row, col = divmod(i, msg.width)
        base = row * msg.row_step + col * msg.point_step
        x, y, z = struct.unpack_from('<fff', data, base)
        rgb = struct.unpack_from('<I', data, base + 16)[0] if msg.point_step >= 20 else None
        out.append((x, y, z, rgb, data[base + 12:base + 16], data[base + 20:base + msg.point_step]))
    return out


def sample_points(n=37, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(n, 3)) * 2).astype(np.float32), rng.integers(0, 256, (n, 3), dtype=np.uint8)


@pytest.mark.parametrize('fam', FAMILIES)
def test_points_to_pointcloud2_layout_matches_depth_image_proc(fam):
    pts, cols = sample_points()
    cls = cls_of(fam, PC2)
    msg = ma.points_to_pointcloud2(pts, cols, header=ma.make_header(42, 'world', cls), cls=cls)
    fields = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    assert fields == [('x', 0, 7, 1), ('y', 4, 7, 1), ('z', 8, 7, 1), ('rgb', 16, 7, 1)]
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, 37, 32, 37 * 32)
    assert msg.is_dense and not msg.is_bigendian
    for (x, y, z, rgb, pad1, pad2), p, c in zip(unpack_xyzrgb(msg), pts, cols):
        assert (x, y, z) == tuple(p)
        assert rgb == (int(c[0]) << 16) | (int(c[1]) << 8) | int(c[2])  # 0x00RRGGBB
        assert pad1 == bytes(4) and pad2 == bytes(12)


@pytest.mark.parametrize('fam', FAMILIES)
def test_points_without_colour_use_16_byte_points(fam):
    pts, _ = sample_points(5)
    msg = ma.points_to_pointcloud2(pts.astype(np.float64), cls=cls_of(fam, PC2))
    assert [f.name for f in msg.fields] == ['x', 'y', 'z'] and msg.point_step == 16
    assert [r[:3] for r in unpack_xyzrgb(msg)] == [tuple(p) for p in pts]


@pytest.mark.parametrize('fam', FAMILIES)
def test_packed_points_have_no_padding_and_read_back(fam):
    # magp/points' layout: x y z rgb confidence at 0 4 8 12 16, 20 bytes a point
    pts, cols = sample_points()
    conf = np.linspace(0, 1, len(pts), dtype=np.float32)
    cls = cls_of(fam, PC2)
    msg = ma.points_to_pointcloud2(pts, cols, cls=cls, fields_extra={'confidence': conf},
                                   packed=True)
    fields = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    assert fields == [('x', 0, 7, 1), ('y', 4, 7, 1), ('z', 8, 7, 1), ('rgb', 12, 7, 1),
                      ('confidence', 16, 7, 1)]
    assert (msg.point_step, msg.row_step, len(bytes(msg.data))) == (20, 37 * 20, 37 * 20)
    data = bytes(msg.data)
    for i, (p, c) in enumerate(zip(pts, cols)):
        x, y, z, rgb, cf = struct.unpack_from('<fffIf', data, 20 * i)
        assert (x, y, z) == tuple(p) and cf == conf[i]
        assert rgb == (int(c[0]) << 16) | (int(c[1]) << 8) | int(c[2])
    back = ma.pointcloud2_to_numpy(msg)
    np.testing.assert_array_equal(np.stack([back['x'], back['y'], back['z']], -1), pts)
    np.testing.assert_array_equal(back['confidence'], conf)
    # a float64 extra field aligns the point to 8 bytes, still without the 16-byte padding
    wide = ma.points_to_pointcloud2(pts, cols, cls=cls, packed=True,
                                    fields_extra={'t': conf.astype(np.float64)})
    assert [(f.name, f.offset) for f in wide.fields][3:] == [('rgb', 12), ('t', 16)]
    assert wide.point_step == 24
    np.testing.assert_array_equal(ma.pointcloud2_to_numpy(wide)['t'], conf.astype(np.float64))


@pytest.mark.parametrize('fam', FAMILIES)
def test_organised_cloud_keeps_nan_and_unorganised_drops_it(fam):
    rng = np.random.default_rng(1)
    grid = rng.normal(size=(4, 6, 3)).astype(np.float32)
    cols = rng.integers(0, 256, (4, 6, 3), dtype=np.uint8)
    grid[1, 2] = np.nan
    grid[3, 5, 2] = np.inf
    cls = cls_of(fam, PC2)
    org = ma.points_to_pointcloud2(grid, cols, cls=cls, organized=True)
    assert (org.height, org.width, org.is_dense) == (4, 6, False)
    arr = ma.pointcloud2_to_numpy(org)
    assert arr.shape == (4, 6)
    np.testing.assert_array_equal(np.stack([arr['x'], arr['y'], arr['z']], -1), grid)

    flat = ma.points_to_pointcloud2(grid, cols, cls=cls)
    keep = np.isfinite(grid).all(-1)
    assert (flat.height, flat.width, flat.is_dense) == (1, int(keep.sum()), True)
    rows = unpack_xyzrgb(flat)
    np.testing.assert_array_equal([r[:3] for r in rows], grid[keep])
    c = cols[keep].astype(np.uint32)
    assert [r[3] for r in rows] == list((c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2])

    kept = ma.points_to_pointcloud2(grid, cls=cls, drop_invalid=False)
    assert (kept.width, kept.is_dense) == (24, False)


@pytest.mark.parametrize('fam', FAMILIES)
def test_extra_fields(fam):
    pts, cols = sample_points(9)
    conf = np.linspace(0, 1, 9, dtype=np.float32)
    ids = np.arange(9, dtype=np.uint16)
    normals = np.random.default_rng(2).normal(size=(9, 3))
    msg = ma.points_to_pointcloud2(pts, cols, cls=cls_of(fam, PC2),
                                   extra_fields={'confidence': conf, 'id': ids, 'normal': normals})
    layout = {f.name: (f.offset, f.datatype, f.count) for f in msg.fields}
    assert layout['confidence'] == (20, 7, 1)
    assert layout['id'] == (24, 4, 1)
    assert layout['normal'] == (32, 8, 3)
    assert msg.point_step == 64
    data = bytes(msg.data)
    for i in range(9):
        assert struct.unpack_from('<f', data, i * 64 + 20)[0] == conf[i]
        assert struct.unpack_from('<H', data, i * 64 + 24)[0] == ids[i]
        assert struct.unpack_from('<3d', data, i * 64 + 32) == tuple(normals[i])
    arr = ma.pointcloud2_to_numpy(msg)
    np.testing.assert_array_equal(arr['normal'], normals)
    # the alias named in the brief
    alias = ma.points_to_pointcloud2(pts, cols, cls=cls_of(fam, PC2), fields_extra={'confidence': conf})
    assert [f.name for f in alias.fields] == ['x', 'y', 'z', 'rgb', 'confidence']
    assert alias.point_step == 32


def test_points_to_pointcloud2_rejects_bad_arrays():
    pts, cols = sample_points(4)
    with pytest.raises(ValueError, match='expected \\(N,3\\) or \\(H,W,3\\)'):
        ma.points_to_pointcloud2(np.zeros((4, 2)))
    with pytest.raises(ValueError, match='expected uint8'):
        ma.points_to_pointcloud2(pts, cols.astype(np.float32))
    with pytest.raises(ValueError, match='organized=True needs'):
        ma.points_to_pointcloud2(pts, organized=True)
    with pytest.raises(ValueError, match="extra field 'c' has shape"):
        ma.points_to_pointcloud2(pts, extra_fields={'c': np.zeros(3, np.float32)})
    with pytest.raises(ValueError, match='clashes'):
        ma.points_to_pointcloud2(pts, extra_fields={'x': np.zeros(4, np.float32)})


def test_pointcloud_families_serialise_identically():
    pts, cols = sample_points(11)
    conf = np.ones(11, np.float32)
    msgs = [ma.points_to_pointcloud2(pts, cols, header=ma.make_header(5, 'world', cls_of(f, PC2)),
                                     cls=cls_of(f, PC2), extra_fields={'confidence': conf})
            for f in FAMILIES]
    assert canonical_cdr(msgs[0], PC2) == canonical_cdr(msgs[1], PC2)
    # read back after crossing the wire in both directions
    from_rclpy = TS.deserialize_cdr(serialize_message(msgs[0]), PC2)
    from_rosbags = deserialize_message(bytes(TS.serialize_cdr(msgs[1], PC2)), cls_of('rclpy', PC2))
    for m in (from_rclpy, from_rosbags):
        arr = ma.pointcloud2_to_numpy(m)
        np.testing.assert_array_equal(np.stack([arr['x'], arr['y'], arr['z']], -1), pts)


# ---- reading any PointCloud2 ------------------------------------------------------

# name, datatype, struct code, count, offset: every datatype, a count>1 field, gaps
ODD_FIELDS = [('a', 1, 'b', 1, 0), ('b', 2, 'B', 1, 1), ('c', 3, 'h', 1, 2), ('d', 4, 'H', 2, 4),
              ('e', 5, 'i', 1, 12), ('f', 6, 'I', 1, 16), ('g', 7, 'f', 3, 24), ('h', 8, 'd', 1, 40)]
ODD_STEP = 56  # bytes 8..11, 20..23, 36..39, 48..55 are padding


def odd_cloud(fam, big, height, width, row_pad, seed=3):
    """A cloud written by hand with struct (independent writer); returns msg, expected."""
    rng = np.random.default_rng(seed)
    order = '>' if big else '<'
    expected = {}
    for name, dt, code, count, _ in ODD_FIELDS:
        dtype = np.dtype(ma.DATATYPES[dt])
        if dtype.kind == 'f':
            vals = rng.normal(size=(height, width, count)).astype(dtype)
        else:
            info = np.iinfo(dtype)
            vals = rng.integers(info.min, info.max, (height, width, count), dtype=dtype, endpoint=True)
        expected[name] = vals
    rows = []
    for r in range(height):
        row = bytearray(b'\xee' * (width * ODD_STEP + row_pad))
        for c in range(width):
            for name, dt, code, count, off in ODD_FIELDS:
                struct.pack_into(f'{order}{count}{code}', row, c * ODD_STEP + off,
                                 *expected[name][r, c].tolist())
        rows.append(bytes(row))
    cls = cls_of(fam, PC2)
    PointField = cls_of(fam, 'sensor_msgs/msg/PointField')
    data = b''.join(rows)
    msg = cls(header=ma.make_header(0, 'x', cls), height=height, width=width,
              fields=[PointField(name=n, offset=o, datatype=dt, count=k) for n, dt, _, k, o in ODD_FIELDS],
              is_bigendian=big, point_step=ODD_STEP, row_step=width * ODD_STEP + row_pad,
              data=ma.to_uint8_field(data, cls), is_dense=True)
    return msg, expected


@pytest.mark.parametrize('fam', FAMILIES)
@pytest.mark.parametrize('big', [False, True])
@pytest.mark.parametrize('height,width,row_pad', [(1, 7, 0), (3, 5, 0), (3, 5, 6)])
def test_pointcloud2_to_numpy_reads_any_layout(fam, big, height, width, row_pad):
    msg, expected = odd_cloud(fam, big, height, width, row_pad)
    arr = ma.pointcloud2_to_numpy(msg)
    assert arr.shape == ((width,) if height == 1 else (height, width))
    assert list(arr.dtype.names) == [f[0] for f in ODD_FIELDS]
    for name, dt, _, count, _ in ODD_FIELDS:
        assert arr.dtype[name].base == np.dtype(ma.DATATYPES[dt]).newbyteorder('=')
        want = expected[name] if count > 1 else expected[name][..., 0]
        np.testing.assert_array_equal(arr[name], want.reshape(arr.shape + want.shape[2:]))
    if not big:
        assert np.shares_memory(arr, ma.as_uint8(msg.data))  # zero-copy


@pytest.mark.parametrize('fam', FAMILIES)
def test_malformed_pointclouds_raise(fam):
    def broken(**kw):
        msg, _ = odd_cloud(fam, False, 2, 3, 0)
        for k, v in kw.items():
            setattr(msg, k, v)
        return msg

    PointField = cls_of(fam, 'sensor_msgs/msg/PointField')
    cases = [
        (dict(row_step=100), r'row_step is 100, expected >= width \* point_step = 168'),
        (dict(height=3), r'data has 336 bytes, expected row_step \* height = 504'),
        (dict(point_step=40), r"fields\['h'\] spans bytes 40..48, expected within point_step = 40"),
        (dict(fields=[PointField(name='q', offset=0, datatype=9, count=1)]), r"\['q'\].datatype is 9"),
        (dict(fields=[PointField(name='q', offset=0, datatype=7, count=1)] * 2), "'q' twice"),
        (dict(point_step=0), 'point_step is 0, expected > 0'),
    ]
    for kw, match in cases:
        with pytest.raises(MessageFormatError, match=match):
            ma.pointcloud2_to_numpy(broken(**kw))


# ---- depth_image_proc -------------------------------------------------------------

def depth_image_proc_reference(raw, encoding, fx, fy, cx, cy, colour=None):
    """Per-pixel transcription of depth_image_proc::convertDepth / convertRgb in float32
    (image_geometry P adjusted for binning/ROI is passed in): bytes of an xyz(rgb) cloud."""
    f32 = np.float32
    if encoding == '16UC1':
        unit = float(f32(1) * f32(0.001))
    else:
        unit = 1.0
    center_x, center_y = f32(cx), f32(cy)
    constant_x, constant_y = f32(unit / fx), f32(unit / fy)
    h, w = raw.shape
    step = 32 if colour is not None else 16
    out = bytearray(h * w * step)
    for v in range(h):
        for u in range(w):
            d = raw[v, u]
            base = (v * w + u) * step
            valid = d != 0 if encoding == '16UC1' else np.isfinite(d)
            if not valid:
                xyz = (f32(np.nan),) * 3
            else:
                depth = f32(d)
                with np.errstate(over='ignore'):
                    xyz = ((f32(u) - center_x) * depth * constant_x,
                           (f32(v) - center_y) * depth * constant_y,
                           depth * f32(0.001) if encoding == '16UC1' else depth)
            struct.pack_into('<3f', out, base, *xyz)
            if colour is not None:
                r, g, b = colour[v, u]
                out[base + 16:base + 19] = bytes([b, g, r])
    return bytes(out)


def make_depth(encoding, h, w, seed=4):
    rng = np.random.default_rng(seed)
    if encoding == '16UC1':
        raw = rng.integers(0, 8000, (h, w), dtype=np.uint16)
        raw[rng.random((h, w)) < 0.2] = 0
    else:
        raw = rng.uniform(0.1, 8, (h, w)).astype(np.float32)
        raw[rng.random((h, w)) < 0.1] = np.nan
        raw[0, 0], raw[0, 1], raw[1, 0] = np.inf, 0.0, -1.0  # depth_image_proc keeps 0 and -1
    return raw


def cam_info(fam, w, h, **kw):
    K = np.array([[301.3, 0, 0.47 * w], [0, 299.1, 0.53 * h], [0, 0, 1]])
    P = np.array([[290.2, 0, 0.49 * w, 0], [0, 288.7, 0.51 * h, 0], [0, 0, 1, 0]])  # rectified != K
    msg = ma.intrinsics_to_camera_info(K, w, h, cls=cls_of(fam, 'sensor_msgs/msg/CameraInfo'), P=P)
    for k, v in kw.items():
        setattr(msg, k, v)
    return msg


@pytest.mark.parametrize('fam', FAMILIES)
@pytest.mark.parametrize('encoding', ['16UC1', '32FC1'])
def test_depth_to_pointcloud2_xyz_matches_depth_image_proc(fam, encoding):
    h, w = 6, 9
    raw = make_depth(encoding, h, w)
    depth = ma.numpy_to_image(raw, encoding, header=ma.make_header(77, 'cam_optical', cls_of(fam, PC2)),
                              cls=cls_of(fam, 'sensor_msgs/msg/Image'))
    info = cam_info(fam, w, h)
    cloud = ma.depth_to_pointcloud2(depth, info, cls=cls_of(fam, PC2))
    assert (cloud.height, cloud.width, cloud.point_step, cloud.row_step) == (h, w, 16, 16 * w)
    assert [(f.name, f.offset, f.datatype, f.count) for f in cloud.fields] == [
        ('x', 0, 7, 1), ('y', 4, 7, 1), ('z', 8, 7, 1)]
    assert cloud.is_dense is False or cloud.is_dense == 0
    assert ma.stamp_to_ns(cloud.header) == 77 and cloud.header.frame_id == 'cam_optical'
    fx, fy, cx, cy = info.p[0], info.p[5], info.p[2], info.p[6]
    assert bytes(cloud.data) == depth_image_proc_reference(raw, encoding, fx, fy, cx, cy)
    # and it is the right geometry: z = depth in metres, x = (u - cx) z / fx
    arr = ma.pointcloud2_to_numpy(cloud)
    metres = raw.astype(np.float64) * (0.001 if encoding == '16UC1' else 1.0)
    ok = np.isfinite(metres) & (metres != 0)
    u = np.arange(w)[None, :].repeat(h, 0)
    np.testing.assert_allclose(arr['z'][ok], metres[ok], rtol=1e-6)
    np.testing.assert_allclose(arr['x'][ok], ((u - cx) * metres / fx)[ok], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize('fam', FAMILIES)
@pytest.mark.parametrize('encoding', ['rgb8', 'bgr8', 'rgba8', 'bgra8', 'mono8'])
def test_depth_to_pointcloud2_xyzrgb_matches_depth_image_proc(fam, encoding):
    h, w = 5, 7
    raw = make_depth('16UC1', h, w, seed=5)
    depth = ma.numpy_to_image(raw, '16UC1', cls=cls_of(fam, 'sensor_msgs/msg/Image'))
    rng = np.random.default_rng(6)
    _, ch, _ = ma.encoding_info(encoding)
    pix = rng.integers(0, 256, (h, w, ch), dtype=np.uint8)
    # a padded colour image, written by hand
    rgb_msg = image_msg(fam, b''.join(pix[r].tobytes() + b'\x01\x02' for r in range(h)), h, w,
                        w * ch + 2, encoding)
    rgb = {'rgb8': pix, 'rgba8': pix[..., :3], 'bgr8': pix[..., ::-1], 'bgra8': pix[..., 2::-1],
           'mono8': np.repeat(pix, 3, axis=2)}[encoding]
    info = cam_info(fam, w, h)
    cloud = ma.depth_to_pointcloud2(depth, info, rgb_msg, cls=cls_of(fam, PC2))
    assert [(f.name, f.offset) for f in cloud.fields] == [('x', 0), ('y', 4), ('z', 8), ('rgb', 16)]
    assert cloud.point_step == 32
    fx, fy, cx, cy = info.p[0], info.p[5], info.p[2], info.p[6]
    assert bytes(cloud.data) == depth_image_proc_reference(raw, '16UC1', fx, fy, cx, cy, rgb)


@pytest.mark.parametrize('fam', FAMILIES)
def test_depth_to_pointcloud2_with_binning_and_roi(fam):
    full_w, full_h = 40, 30
    info = cam_info(fam, full_w, full_h, binning_x=2, binning_y=2)
    for k, v in dict(x_offset=8, y_offset=6, width=20, height=12).items():
        setattr(info.roi, k, v)
    h, w = 6, 10
    raw = make_depth('32FC1', h, w, seed=7)
    depth = ma.numpy_to_image(raw, '32FC1', cls=cls_of(fam, 'sensor_msgs/msg/Image'))
    cloud = ma.depth_to_pointcloud2(depth, info, cls=cls_of(fam, PC2))
    P = np.asarray(info.p).reshape(3, 4)
    fx, fy = P[0, 0] * (1.0 / 2), P[1, 1] * (1.0 / 2)
    cx, cy = (P[0, 2] - 8) * (1.0 / 2), (P[1, 2] - 6) * (1.0 / 2)
    assert bytes(cloud.data) == depth_image_proc_reference(raw, '32FC1', fx, fy, cx, cy)


@pytest.mark.parametrize('fam', FAMILIES)
def test_depth_to_pointcloud2_rejects_mismatches(fam):
    raw = make_depth('16UC1', 4, 6)
    depth = ma.numpy_to_image(raw, '16UC1', cls=cls_of(fam, 'sensor_msgs/msg/Image'))
    with pytest.raises(MessageFormatError, match='describes a 8 x 4 image .* expected the image size 6 x 4'):
        ma.depth_to_pointcloud2(depth, cam_info(fam, 8, 4))
    small = ma.numpy_to_image(np.zeros((4, 5, 3), np.uint8), 'rgb8', cls=cls_of(fam, 'sensor_msgs/msg/Image'))
    with pytest.raises(MessageFormatError, match='rgb Image is 5 x 4, expected the depth size 6 x 4'):
        ma.depth_to_pointcloud2(depth, cam_info(fam, 6, 4), small)
    with pytest.raises(MessageFormatError, match="depth image is 'rgb8'"):
        ma.depth_to_pointcloud2(small, cam_info(fam, 5, 4))
    with pytest.raises(MessageFormatError, match='CameraInfo.p has fx=0.0'):
        ma.depth_to_pointcloud2(depth, cam_info(fam, 6, 4, p=np.zeros(12)))


def test_numpy_fallbacks_match_the_cv2_paths(monkeypatch):
    """Without OpenCV the channel shuffles fall back to numpy, with the same bytes."""
    import msg_adapters.image as image_mod
    import msg_adapters.pointcloud as pc_mod
    pts, cols = sample_points(23)
    h, w = 3, 4
    raw = make_depth('16UC1', h, w)
    depth = ma.numpy_to_image(raw, '16UC1')
    info = cam_info('rclpy', w, h)
    images = {e: ma.numpy_to_image(np.random.default_rng(8).integers(0, 256, (h, w, ma.encoding_info(e)[1]),
                                                                     dtype=np.uint8).squeeze(), e)
              for e in ('rgb8', 'bgr8', 'rgba8', 'bgra8', 'mono8')}

    def outputs():
        out = [bytes(ma.points_to_pointcloud2(pts, cols).data)]
        for m in images.values():
            out.append(bytes(ma.depth_to_pointcloud2(depth, info, m).data))
            out.append(ma.image_to_rgb(m).tobytes())
        return out

    with_cv2 = outputs()
    monkeypatch.setattr(pc_mod, '_cv2', lambda: None)
    monkeypatch.setattr(image_mod, '_cv2', lambda: None)
    assert outputs() == with_cv2


def test_depth_to_pointcloud2_same_bytes_from_rclpy_and_rosbags_inputs():
    h, w = 4, 6
    raw = make_depth('32FC1', h, w, seed=9)
    pix = np.random.default_rng(10).integers(0, 256, (h, w, 3), dtype=np.uint8)
    clouds = []
    for fam in FAMILIES:
        Image = cls_of(fam, 'sensor_msgs/msg/Image')
        header = ma.make_header(123, 'cam', Image)
        depth = ma.numpy_to_image(raw, '32FC1', header=header, cls=Image)
        rgb = ma.numpy_to_image(pix, 'bgr8', header=header, cls=Image)
        clouds.append(ma.depth_to_pointcloud2(depth, cam_info(fam, w, h), rgb, cls=cls_of(fam, PC2)))
    assert canonical_cdr(clouds[0], PC2) == canonical_cdr(clouds[1], PC2)


def test_rclpy_field_checks_accept_every_built_message():
    """With ROS_PYTHON_CHECK_FIELDS=1 rosidl asserts every field's type on assignment."""
    import os
    import subprocess
    import sys
    code = '''
import numpy as np, msg_adapters as ma
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Image
assert Image()._check_fields
h = ma.make_header(1, 'f')
K = np.array([[500., 0, 2], [0, 500, 2], [0, 0, 1]])
msgs = [ma.numpy_to_image(np.zeros((4, 5, 3), np.uint8), 'rgb8', h),
        ma.numpy_to_image(np.zeros((4, 5), np.uint16), '16UC1', h),
        ma.intrinsics_to_camera_info(K, 5, 4, h),
        ma.points_to_pointcloud2(np.zeros((4, 5, 3)), np.zeros((4, 5, 3), np.uint8), h, organized=True,
                                 extra_fields={'confidence': np.ones((4, 5), np.float32)}),
        ma.tokens_to_msg(np.zeros((2, 3, 4), np.float32), h)]
msgs.append(ma.depth_to_pointcloud2(msgs[1], msgs[2], msgs[0]))
from geometry_msgs.msg import Pose, PoseStamped, Transform, TransformStamped
msgs += [ma.matrix_to_pose(np.eye(4), c, h) for c in (Pose, PoseStamped, Transform, TransformStamped)]
for m in msgs:
    serialize_message(m)
'''
    env = dict(os.environ, ROS_PYTHON_CHECK_FIELDS='1')
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    subprocess.run([sys.executable, '-c', code], check=True, env=env, cwd=root)
