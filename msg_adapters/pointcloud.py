"""sensor_msgs/PointCloud2 <-> numpy, and depth images to clouds like depth_image_proc.

Layout written (the one sensor_msgs' PointCloud2Modifier::setPointCloud2FieldsByString
gives depth_image_proc): x, y, z FLOAT32 at 0, 4, 8 plus 4 bytes padding; then rgb
FLOAT32 at 16 (uint32 0x00RRGGBB reinterpreted, little endian: bytes b g r 0) plus 12
bytes padding. So point_step is 16 for xyz and 32 for xyzrgb. Extra fields go after
the last used byte (naturally aligned) and point_step is rounded up to 16.
"""

from __future__ import annotations

import array
import sys

import numpy as np

from .camera_info import camera_info_to_projection
from .classes import (RCLPY, as_uint8, build, coerce_header, family, make_header, msg_class,
                      resolve_target, stamp_to_ns)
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
        name, dt, off, count = str(f.name), int(f.datatype), int(f.offset), int(f.count)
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
    return np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                     'itemsize': point_step})


def pointcloud2_to_numpy(msg) -> np.ndarray:
    """Structured array with one named field per PointField: shape (width,) when
    height == 1, else (height, width). count > 1 fields are sub-arrays, padding between
    fields and at row ends is skipped. A view of ``msg.data`` for native byte order;
    big-endian clouds are converted to native."""
    h, w = int(msg.height), int(msg.width)
    ps, rs = int(msg.point_step), int(msg.row_step)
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


def _new_cloud(target, header, height, width, layout, point_step, is_dense, fill):
    """Allocate data for ``height * width`` points, let ``fill(uint8 (N, point_step))``
    write it in place, and build the message."""
    n = height * width
    if family(target) == RCLPY:
        buf = array.array('B', [0]) * (n * point_step)  # fastest zeroed array.array
        view = np.frombuffer(buf, dtype=np.uint8)
    else:
        buf = view = np.zeros(n * point_step, dtype=np.uint8)
    if n:
        fill(view.reshape(n, point_step))
    del view  # release the export so the array.array stays resizable
    PointField = msg_class(target, 'sensor_msgs/msg/PointField')
    return build(
        target,
        header=coerce_header(header, target),
        height=height, width=width,
        fields=[_point_field(PointField, *f) for f in layout],
        is_bigendian=_NATIVE_BIG, point_step=point_step, row_step=width * point_step,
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
                          extra_fields=None, drop_invalid=None, *, fields_extra=None):
    """PointCloud2 of class ``cls`` (None: rclpy's) from float points.

    points: (N,3), or (H,W,3). organized=True keeps the (H,W) grid (height=H, width=W)
    and NaN points; otherwise points are flattened (height=1) and, unless
    ``drop_invalid=False``, points with a non-finite coordinate are dropped together
    with their colour and extra values. colors: uint8 (..., 3) RGB, packed into an
    ``rgb`` field as depth_image_proc does. extra_fields (alias fields_extra): dict
    name -> array of shape (...) or (..., count) of a PointField dtype, e.g.
    {'confidence': float32 (N,)}. is_dense is True only when no point has NaN/Inf.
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
    flat = pts.reshape(-1, 3)
    finite = np.isfinite(flat).all(axis=1)
    dense = bool(finite.all())
    if drop_invalid is None:
        drop_invalid = not organized
    if drop_invalid and organized:
        raise ValueError('drop_invalid=True cannot keep an organized grid')
    if drop_invalid and not dense:
        flat = flat[finite]
        colors = colors[finite] if colors is not None else None
        extras = [(n, a[finite], c) for n, a, c in extras]
        dense = True
    height, width = (lead if organized else (1, flat.shape[0]))

    layout = [('x', 0, FLOAT32), ('y', 4, FLOAT32), ('z', 8, FLOAT32)]
    end = 16
    if colors is not None:
        layout.append(('rgb', 16, FLOAT32))
        end = 20
    extra_layout = []
    for name, arr, count in extras:
        dt = arr.dtype.newbyteorder('=')
        end = -(-end // dt.itemsize) * dt.itemsize
        layout.append((name, end, _DATATYPE_OF[dt], count))
        extra_layout.append((name, end, dt, count, arr))
        end += dt.itemsize * count
    point_step = -(-end // 16) * 16

    def fill(rows):
        f32 = rows.view(np.float32)
        f32[:, 0:3] = flat
        if colors is not None:
            little = 19 if _NATIVE_BIG else 16  # byte of blue in the uint32
            step = -1 if _NATIVE_BIG else 1
            rows[:, little] = colors[:, 2]
            rows[:, little + step] = colors[:, 1]
            rows[:, little + 2 * step] = colors[:, 0]
        for name, off, dt, count, arr in extra_layout:
            col = rows[:, off:off + dt.itemsize * count].view(dt)
            col[:] = arr

    target = resolve_target(cls, 'sensor_msgs/msg/PointCloud2')
    return _new_cloud(target, header, int(height), int(width), layout, point_step, dense, fill)


# ---- depth_image_proc ---------------------------------------------------------------

_COLOUR_OFFSETS = {  # encoding -> (red, green, blue) byte offsets, as depth_image_proc
    'rgb8': (0, 1, 2), 'rgba8': (0, 1, 2), 'bgr8': (2, 1, 0), 'bgra8': (2, 1, 0),
    'mono8': (0, 0, 0),
}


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

    rgb = None
    if rgb_msg is not None:
        if (int(rgb_msg.width), int(rgb_msg.height)) != (w, h):
            raise MessageFormatError(
                f'rgb Image is {rgb_msg.width} x {rgb_msg.height}, expected the depth size {w} x {h}')
        if rgb_msg.encoding in _COLOUR_OFFSETS:
            img = image_to_numpy(rgb_msg)
            if img.ndim == 2:
                img = img[..., None]
            r, g, b = _COLOUR_OFFSETS[rgb_msg.encoding]
            rgb = (img[..., r], img[..., g], img[..., b])
        else:
            img = image_to_rgb(rgb_msg)
            rgb = (img[..., 0], img[..., 1], img[..., 2])

    layout = [('x', 0, FLOAT32), ('y', 4, FLOAT32), ('z', 8, FLOAT32)]
    if rgb is not None:
        layout.append(('rgb', 16, FLOAT32))
    point_step = 32 if rgb is not None else 16
    invalid = ~valid

    def fill(rows):
        f32 = rows.view(np.float32).reshape(h, w, point_step // 4)
        f32[..., 0] = x
        f32[..., 1] = y
        f32[..., 2] = z
        if invalid.any():
            f32[..., 0:3][invalid] = np.nan
        if rgb is not None:
            b8 = rows.reshape(h, w, point_step)
            little = 19 if _NATIVE_BIG else 16
            step = -1 if _NATIVE_BIG else 1
            b8[..., little] = rgb[2]
            b8[..., little + step] = rgb[1]
            b8[..., little + 2 * step] = rgb[0]

    target = resolve_target(cls, 'sensor_msgs/msg/PointCloud2')
    header = make_header(stamp_to_ns(depth_msg.header.stamp), depth_msg.header.frame_id, target)
    return _new_cloud(target, header, h, w, layout, point_step, False, fill)
