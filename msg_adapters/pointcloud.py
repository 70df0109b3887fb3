"""sensor_msgs/PointCloud2 <-> numpy, and depth images to clouds like depth_image_proc.

Layout written (the one sensor_msgs' PointCloud2Modifier::setPointCloud2FieldsByString
gives depth_image_proc): x, y, z FLOAT32 at 0, 4, 8 plus 4 bytes padding; then rgb
FLOAT32 at 16 (uint32 0x00RRGGBB reinterpreted, little endian: bytes b g r 0) plus 12
bytes padding. So point_step is 16 for xyz and 32 for xyzrgb. Extra fields go after
the last used byte (naturally aligned) and point_step is rounded up to 16.

`points_to_pointcloud2(..., packed=True)` leaves the padding out: x y z at 0, 4, 8, rgb at
12, extra fields after, point_step rounded up to the widest field only (20 bytes for
xyz + rgb + a float32). Readers that go by the fields' offsets (RViz, Foxglove, PCL's
fromROSMsg, `pointcloud2_to_numpy`) read both; the packed cloud is 5/8 of the bytes to
serialise, send and compress.
"""

from __future__ import annotations

import sys

import numpy as np

from .camera_info import camera_info_to_projection
from .classes import (as_uint8, build, coerce_header, make_header, msg_class, resolve_target,
                      stamp_to_ns, uint8_buffer, uint_field)
from .errors import MessageFormatError
from .image import image_to_numpy, image_to_rgb

INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
DATATYPES = {INT8: 'i1', UINT8: 'u1', INT16: 'i2', UINT16: 'u2',
             INT32: 'i4', UINT32: 'u4', FLOAT32: 'f4', FLOAT64: 'f8'}
_DATATYPE_OF = {np.dtype(v): k for k, v in DATATYPES.items()}
_NATIVE_BIG = sys.byteorder == 'big'


def fields_dtype(fields, point_step: int, is_bigendian: bool) -> np.dtype:
    """numpy structured dtype (itemsize = point_step) for a list of PointFields."""
    order = '>' if is_bigendian else '<'
    names, formats, offsets = [], [], []
    for f in fields:
        name = str(f.name)
        dt = uint_field(f.datatype, f'PointCloud2.fields[{name!r}].datatype', 8)
        off = uint_field(f.offset, f'PointCloud2.fields[{name!r}].offset')
        count = uint_field(f.count, f'PointCloud2.fields[{name!r}].count')
        if dt not in DATATYPES:
            raise MessageFormatError(
                f'PointCloud2.fields[{name!r}].datatype is {dt}, expected 1..8 (INT8..FLOAT64)')
        if name in names:
            raise MessageFormatError(f'PointCloud2.fields has {name!r} twice, expected unique names')
        if not name:
            raise MessageFormatError('PointCloud2.fields has an empty name, expected a field name')
        count = count or 1  # some writers leave count 0 for scalars
        base = np.dtype(order + DATATYPES[dt])
        if off < 0 or off + base.itemsize * count > point_step:
            raise MessageFormatError(
                f'PointCloud2.fields[{name!r}] spans bytes {off}..{off + base.itemsize * count}, '
                f'expected within point_step = {point_step}')
        names.append(name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(off)
    try:
        return np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                         'itemsize': point_step})
    except ValueError as e:  # numpy items are limited to 2**31 - 1 bytes
        raise MessageFormatError(f'PointCloud2.point_step is {point_step}: {e}') from None


def pointcloud2_to_numpy(msg) -> np.ndarray:
    """Structured array with one named field per PointField: shape (width,) when
    height == 1, else (height, width). count > 1 fields are sub-arrays, padding between
    fields and at row ends is skipped. A view of ``msg.data`` for native byte order;
    big-endian clouds are converted to native."""
    h, w = uint_field(msg.height, 'PointCloud2.height'), uint_field(msg.width, 'PointCloud2.width')
    ps = uint_field(msg.point_step, 'PointCloud2.point_step')
    rs = uint_field(msg.row_step, 'PointCloud2.row_step')
    if w > 0 and ps <= 0:
        raise MessageFormatError(f'PointCloud2.point_step is {ps}, expected > 0')
    if rs < w * ps:
        raise MessageFormatError(
            f'PointCloud2.row_step is {rs}, expected >= width * point_step = {w * ps}')
    big = bool(msg.is_bigendian)
    dtype = fields_dtype(msg.fields, ps, big)
    data = as_uint8(msg.data, 'PointCloud2.data')
    if data.size != rs * h:
        raise MessageFormatError(
            f'PointCloud2.data has {data.size} bytes, expected row_step * height = {rs * h}')
    if h == 0 or w == 0:
        arr = np.zeros((h, w), fields_dtype(msg.fields, ps, _NATIVE_BIG))
    else:
        arr = np.ndarray((h, w), dtype, buffer=data, strides=(rs, ps))
        if big != _NATIVE_BIG:
            arr = arr.astype(fields_dtype(msg.fields, ps, _NATIVE_BIG))
    return arr[0] if h == 1 else arr


def _point_field(PointField, name, offset, datatype, count=1):
    return PointField(name=name, offset=offset, datatype=datatype, count=count)


def _bytes_at(rows, offset, size):
    """(N,) view of ``size`` bytes at ``offset`` of each row of uint8 (N, point_step):
    numpy copies such void items with memcpy, ~2x faster than per-float strided loops."""
    return rows[:, offset:offset + size].view(f'V{size}')[:, 0]


def _write_xyz(rows, xyz):
    """xyz: C-contiguous little-endian float32 (N,3) into bytes 0..11 of each row."""
    _bytes_at(rows, 0, 12)[:] = xyz.view('V12')[:, 0]


def _cv2():
    try:
        import cv2
    except ImportError:  # numpy fallback, ~2x slower
        return None
    return cv2


# cv2 conversion to b g r a order, per image encoding (depth_image_proc's colour inputs)
_TO_BGRA = {'rgb8': 'COLOR_RGB2BGRA', 'bgr8': 'COLOR_BGR2BGRA', 'rgba8': 'COLOR_RGBA2BGRA',
            'bgra8': None, 'mono8': 'COLOR_GRAY2BGRA'}
# (red, green, blue) channel of each encoding, for the numpy fallback
_RGB_CHANNELS = {'rgb8': (0, 1, 2), 'rgba8': (0, 1, 2), 'bgr8': (2, 1, 0), 'bgra8': (2, 1, 0),
                 'mono8': (0, 0, 0)}


def _bgr0(img, encoding):
    """(N,4) uint8 b g r 0 -- the bytes of little-endian uint32 0x00RRGGBB -- from a
    uint8 image (H,W,C) / (H,W) for mono8, or colours (N,C), in ``encoding``."""
    if img.ndim == 2 and encoding != 'mono8':
        img = img.reshape(-1, 1, img.shape[1])
    cv2 = _cv2()
    if cv2 is not None:
        code = _TO_BGRA[encoding]
        out = np.array(img) if code is None else cv2.cvtColor(img, getattr(cv2, code))
        out = out.reshape(-1, 4)
        u32 = out.view('<u4')  # explicit byte order: alpha is byte 3 on any host
        np.bitwise_and(u32, 0x00FFFFFF, out=u32)
        return out
    chans = img.reshape(-1, 1 if img.ndim == 2 else img.shape[2])
    r, g, b = _RGB_CHANNELS[encoding]
    out = np.zeros((chans.shape[0], 4), np.uint8)
    out[:, 0] = chans[:, b]
    out[:, 1] = chans[:, g]
    out[:, 2] = chans[:, r]
    return out


def _write_rgb(rows, offset, bgr0):
    _bytes_at(rows, offset, 4)[:] = np.ascontiguousarray(bgr0).view('V4')[:, 0]


def _new_cloud(target, header, height, width, layout, point_step, is_dense, fill):
    """Allocate data for ``height * width`` points, let ``fill(uint8 (N, point_step))``
    write it in place, and build the message."""
    n = height * width
    buf, view = uint8_buffer(n * point_step, target)
    if n:
        fill(view.reshape(n, point_step))
    del view  # release the export so the array.array stays resizable
    PointField = msg_class(target, 'sensor_msgs/msg/PointField')
    return build(
        target,
        header=coerce_header(header, target),
        height=height, width=width,
        fields=[_point_field(PointField, *f) for f in layout],
        is_bigendian=False, point_step=point_step, row_step=width * point_step,
        data=buf, is_dense=bool(is_dense))


def _extra_arrays(extra_fields, lead):
    out = []
    for name, arr in (extra_fields or {}).items():
        name = str(name)
        if name in ('x', 'y', 'z', 'rgb'):
            raise ValueError(f'extra field {name!r} clashes with a built-in field')
        arr = np.asarray(arr)
        if arr.dtype == np.bool_:
            arr = arr.astype(np.uint8)
        if arr.dtype.newbyteorder('=') not in _DATATYPE_OF:
            raise ValueError(f'extra field {name!r} has dtype {arr.dtype}, expected one of '
                             'int8, uint8, int16, uint16, int32, uint32, float32, float64')
        if arr.shape == lead:
            count = 1
        elif arr.ndim == len(lead) + 1 and arr.shape[:-1] == lead:
            count = arr.shape[-1]
        else:
            raise ValueError(f'extra field {name!r} has shape {arr.shape}, expected {lead} '
                             f'or {lead} + (count,)')
        out.append((name, arr.reshape(int(np.prod(lead)), count), count))
    return out


def points_to_pointcloud2(points, colors=None, header=None, cls=None, organized=False,
                          extra_fields=None, drop_invalid=None, *, fields_extra=None,
                          packed=False):
    """PointCloud2 of class ``cls`` (None: rclpy's) from float points.

    points: (N,3), or (H,W,3). organized=True keeps the (H,W) grid (height=H, width=W)
    and NaN points; otherwise points are flattened (height=1) and, unless
    ``drop_invalid=False``, points with a non-finite coordinate are dropped together
    with their colour and extra values. colors: uint8 (..., 3) RGB, packed into an
    ``rgb`` field as depth_image_proc does. extra_fields (alias fields_extra): dict
    name -> array of shape (...) or (..., count) of a PointField dtype, e.g.
    {'confidence': float32 (N,)}. is_dense is True only when no point has NaN/Inf.
    packed: no padding (rgb at 12; see the module docstring) instead of
    PointCloud2Modifier's 16-byte-aligned layout.
    """
    extra_fields = extra_fields if extra_fields is not None else fields_extra
    pts = np.asarray(points)
    if pts.ndim not in (2, 3) or pts.shape[-1] != 3 or not np.issubdtype(pts.dtype, np.number):
        raise ValueError(f'points shape is {pts.shape} ({pts.dtype}), expected (N,3) or (H,W,3) floats')
    if organized and pts.ndim != 3:
        raise ValueError(f'organized=True needs points of shape (H,W,3), got {pts.shape}')
    lead = pts.shape[:-1]
    if colors is not None:
        colors = np.asarray(colors)
        if colors.shape != lead + (3,) or colors.dtype != np.uint8:
            raise ValueError(f'colors is {colors.shape} {colors.dtype}, expected uint8 {lead + (3,)}')
        colors = colors.reshape(-1, 3)
    extras = _extra_arrays(extra_fields, lead)
    # float32 first: float64 values beyond float32's range become inf, i.e. invalid
    flat = np.ascontiguousarray(pts.reshape(-1, 3), dtype='<f4')
    dense = bool(np.isfinite(flat).all())
    if drop_invalid is None:
        drop_invalid = not organized
    if drop_invalid and organized:
        raise ValueError('drop_invalid=True cannot keep an organized grid')
    if drop_invalid and not dense:
        ok = np.isfinite(flat)
        finite = ok[:, 0] & ok[:, 1] & ok[:, 2]  # ~10x faster than .all(axis=1)
        flat = flat[finite]
        colors = colors[finite] if colors is not None else None
        extras = [(n, a[finite], c) for n, a, c in extras]
        dense = True
    height, width = (lead if organized else (1, flat.shape[0]))

    layout = [('x', 0, FLOAT32), ('y', 4, FLOAT32), ('z', 8, FLOAT32)]
    end = 12 if packed else 16
    rgb_at = end
    if colors is not None:
        layout.append(('rgb', rgb_at, FLOAT32))
        end += 4
    extra_layout = []
    align = 4
    for name, arr, count in extras:
        dt = arr.dtype.newbyteorder('=')
        end = -(-end // dt.itemsize) * dt.itemsize
        align = max(align, dt.itemsize)
        layout.append((name, end, _DATATYPE_OF[dt], count))
        extra_layout.append((name, end, dt, count, arr))
        end += dt.itemsize * count
    align = align if packed else 16
    point_step = -(-end // align) * align

    def fill(rows):
        _write_xyz(rows, flat)
        if colors is not None:
            _write_rgb(rows, rgb_at, _bgr0(colors, 'rgb8'))
        for _, off, dt, count, arr in extra_layout:
            rows[:, off:off + dt.itemsize * count].view(dt.newbyteorder('<'))[:] = arr

    target = resolve_target(cls, 'sensor_msgs/msg/PointCloud2')
    return _new_cloud(target, header, int(height), int(width), layout, point_step, dense, fill)


# ---- depth_image_proc ---------------------------------------------------------------

def depth_to_pointcloud2(depth_msg, camera_info_msg, rgb_msg=None, cls=None):
    """Organised cloud (height, width of the depth image) identical to depth_image_proc's
    point_cloud_xyz (rgb_msg None) / point_cloud_xyzrgb: P's fx fy cx cy (binning and
    ROI applied), integer pixel coordinates u, v, float32 arithmetic
    x = (u - cx) * d * (unit / fx), z = d * unit; invalid depth (16UC1: 0, 32FC1:
    non-finite) gives NaN x y z; is_dense False; the depth image's header.
    """
    enc = depth_msg.encoding
    if enc not in ('16UC1', '32FC1'):
        raise MessageFormatError(
            f'Image.encoding of the depth image is {enc!r}, expected 16UC1 or 32FC1')
    raw = image_to_numpy(depth_msg)
    h, w = raw.shape
    fx, fy, cx, cy = camera_info_to_projection(camera_info_msg, image_size=(w, h))
    if enc == '16UC1':
        unit = float(np.float32(0.001))  # depth_image_proc: toMeters(T(1)) = 1 * 0.001f
        depth = raw.astype(np.float32)
        valid = raw != 0
        z = depth * np.float32(0.001)
    else:
        unit = 1.0
        depth = raw
        valid = np.isfinite(raw)
        z = raw
    center_x, center_y = np.float32(cx), np.float32(cy)
    constant_x, constant_y = np.float32(unit / fx), np.float32(unit / fy)
    u = np.arange(w, dtype=np.float32)
    v = np.arange(h, dtype=np.float32)[:, None]
    with np.errstate(invalid='ignore', over='ignore'):
        x = (u - center_x) * depth * constant_x
        y = (v - center_y) * depth * constant_y

    bgr0 = None
    if rgb_msg is not None:
        if (uint_field(rgb_msg.width, 'Image.width'), uint_field(rgb_msg.height, 'Image.height')) != (w, h):
            raise MessageFormatError(
                f'rgb Image is {rgb_msg.width} x {rgb_msg.height}, expected the depth size {w} x {h}')
        if rgb_msg.encoding in _TO_BGRA:  # read at depth_image_proc's channel offsets
            bgr0 = _bgr0(image_to_numpy(rgb_msg), rgb_msg.encoding)
        else:  # depth_image_proc converts other encodings to rgb8 first (cv_bridge)
            bgr0 = _bgr0(image_to_rgb(rgb_msg), 'rgb8')

    layout = [('x', 0, FLOAT32), ('y', 4, FLOAT32), ('z', 8, FLOAT32)]
    if bgr0 is not None:
        layout.append(('rgb', 16, FLOAT32))
    point_step = 32 if bgr0 is not None else 16

    xyz = np.empty((h, w, 3), '<f4')
    nan = np.float32(np.nan)
    all_valid = bool(valid.all())
    for i, c in enumerate((x, y, z)):
        xyz[..., i] = c if all_valid else np.where(valid, c, nan)

    def fill(rows):
        _write_xyz(rows, xyz.reshape(-1, 3))
        if bgr0 is not None:
            _write_rgb(rows, 16, bgr0)

    target = resolve_target(cls, 'sensor_msgs/msg/PointCloud2')
    header = make_header(stamp_to_ns(depth_msg.header.stamp), depth_msg.header.frame_id, target)
    return _new_cloud(target, header, h, w, layout, point_step, False, fill)
