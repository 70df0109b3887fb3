"""Geometry tokens as a stamped tensor in a sensor_msgs/PointCloud2 (topic magp/tokens).

Contract: height = views (in the node's ``cameras`` order), width = tokens per view,
exactly one field ``token`` of datatype FLOAT32 (7), offset 0, count = channels C,
point_step = 4 * C, row_step = point_step * width, len(data) = row_step * height,
header.frame_id = the world frame, header.stamp = the input set's stamp.
"""

from __future__ import annotations

import numpy as np

from .classes import as_uint8, build, coerce_header, msg_class, resolve_target, to_uint8_field, uint_field
from .errors import MessageFormatError
from .pointcloud import FLOAT32

TOKEN_FIELD = 'token'


def tokens_to_msg(tokens, header=None, cls=None):
    """PointCloud2 of class ``cls`` (None: rclpy's) carrying float32 tokens (V,T,C)."""
    arr = np.asarray(tokens)
    if arr.ndim != 3 or 0 in arr.shape:
        raise ValueError(f'tokens shape is {arr.shape}, expected (views, tokens, channels) > 0')
    if not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f'tokens dtype is {arr.dtype}, expected float32')
    arr = np.ascontiguousarray(arr, dtype='<f4')
    V, T, C = arr.shape
    target = resolve_target(cls, 'sensor_msgs/msg/PointCloud2')
    PointField = msg_class(target, 'sensor_msgs/msg/PointField')
    return build(
        target,
        header=coerce_header(header, target),
        height=V, width=T,
        fields=[PointField(name=TOKEN_FIELD, offset=0, datatype=FLOAT32, count=C)],
        is_bigendian=False, point_step=4 * C, row_step=4 * C * T,
        data=to_uint8_field(arr, target),
        is_dense=bool(np.isfinite(arr).all()))


def tokens_from_msg(msg) -> np.ndarray:
    """(V,T,C) float32 view of a tokens PointCloud2 (copy only for big-endian data).
    Anything off the contract raises MessageFormatError naming the field."""
    fields = list(msg.fields)
    if len(fields) != 1:
        raise MessageFormatError(
            f'tokens PointCloud2.fields has {len(fields)} fields '
            f'({[str(f.name) for f in fields]}), expected exactly one {TOKEN_FIELD!r}')
    f = fields[0]
    if str(f.name) != TOKEN_FIELD:
        raise MessageFormatError(f'tokens PointCloud2.fields[0].name is {f.name!r}, expected {TOKEN_FIELD!r}')
    if uint_field(f.datatype, 'tokens PointCloud2.fields[0].datatype', 8) != FLOAT32:
        raise MessageFormatError(
            f'tokens PointCloud2.fields[0].datatype is {f.datatype}, expected FLOAT32 ({FLOAT32})')
    if uint_field(f.offset, 'tokens PointCloud2.fields[0].offset') != 0:
        raise MessageFormatError(f'tokens PointCloud2.fields[0].offset is {f.offset}, expected 0')
    C = uint_field(f.count, 'tokens PointCloud2.fields[0].count')
    V = uint_field(msg.height, 'tokens PointCloud2.height')
    T = uint_field(msg.width, 'tokens PointCloud2.width')
    if C < 1:
        raise MessageFormatError(f'tokens PointCloud2.fields[0].count is {C}, expected >= 1 (channels)')
    if uint_field(msg.point_step, 'tokens PointCloud2.point_step') != 4 * C:
        raise MessageFormatError(
            f'tokens PointCloud2.point_step is {msg.point_step}, expected 4 * count = {4 * C}')
    if uint_field(msg.row_step, 'tokens PointCloud2.row_step') != 4 * C * T:
        raise MessageFormatError(
            f'tokens PointCloud2.row_step is {msg.row_step}, expected point_step * width = {4 * C * T}')
    data = as_uint8(msg.data, 'tokens PointCloud2.data')
    if data.size != 4 * C * T * V:
        raise MessageFormatError(
            f'tokens PointCloud2.data has {data.size} bytes, expected row_step * height = {4 * C * T * V}')
    dt = np.dtype('>f4' if msg.is_bigendian else '<f4')
    out = data.view(dt) if data.ctypes.data % 4 == 0 else np.frombuffer(data.tobytes(), dt)
    out = out.reshape(V, T, C)
    return out if dt.isnative else out.astype(np.float32)
