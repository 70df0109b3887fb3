"""sensor_msgs/Image <-> numpy (cv_bridge semantics, no cv_bridge).

Reading returns zero-copy views of ``msg.data`` where the layout allows (native byte
order); they share memory with the message. Big-endian data is converted to native.
"""

from __future__ import annotations

import functools
import re
import sys

import numpy as np

from .classes import as_uint8, build, coerce_header, resolve_target, to_uint8_field, uint_field
from .errors import MessageFormatError

# name -> (dtype, channels, channel order for colour images or None)
_NAMED = {
    'rgb8': ('u1', 3, 'rgb'), 'rgba8': ('u1', 4, 'rgba'),
    'bgr8': ('u1', 3, 'bgr'), 'bgra8': ('u1', 4, 'bgra'),
    'mono8': ('u1', 1, 'mono'), 'mono16': ('u2', 1, 'mono'),
    'rgb16': ('u2', 3, 'rgb'), 'rgba16': ('u2', 4, 'rgba'),
    'bgr16': ('u2', 3, 'bgr'), 'bgra16': ('u2', 4, 'bgra'),
}
# OpenCV-style generic encodings, e.g. 8UC3, 16UC1, 32FC1.
_GENERIC = re.compile(r'^(8U|8S|16U|16S|32S|32F|64F)C([1-4])$')
_GENERIC_DTYPE = {'8U': 'u1', '8S': 'i1', '16U': 'u2', '16S': 'i2', '32S': 'i4',
                  '32F': 'f4', '64F': 'f8'}

ENCODINGS = tuple(_NAMED) + tuple(f'{d}C{c}' for d in _GENERIC_DTYPE for c in range(1, 5))

_NATIVE_BIG = sys.byteorder == 'big'


def encoding_info(encoding: str) -> tuple[np.dtype, int, str | None]:
    """(native dtype, channels, channel order or None) for a supported encoding."""
    if not isinstance(encoding, str):
        raise MessageFormatError(f'Image.encoding is {encoding!r}, expected a string')
    if encoding in _NAMED:
        dt, ch, order = _NAMED[encoding]
        return np.dtype(dt), ch, order
    m = _GENERIC.fullmatch(encoding)  # match() would take "8UC1\n" ($ matches before a final newline)
    if m:
        return np.dtype(_GENERIC_DTYPE[m.group(1)]), int(m.group(2)), None
    raise MessageFormatError(
        f'Image.encoding is {encoding!r}, expected one of: {", ".join(ENCODINGS)}')


def image_to_numpy(msg) -> np.ndarray:
    """(H,W) for one channel, else (H,W,C), in the encoding's dtype.

    Honours ``step`` row padding (strided view) and ``is_bigendian``. A view of
    ``msg.data`` when the data is in native byte order, else a converted copy.
    """
    dtype, ch, _ = encoding_info(msg.encoding)
    h, w = uint_field(msg.height, 'Image.height'), uint_field(msg.width, 'Image.width')
    step = uint_field(msg.step, 'Image.step')
    pixel = dtype.itemsize * ch
    if step < w * pixel:
        raise MessageFormatError(
            f'Image.step is {step}, expected >= width * {pixel} = {w * pixel} '
            f'for encoding {msg.encoding!r}')
    data = as_uint8(msg.data, 'Image.data')
    if data.size != step * h:
        raise MessageFormatError(
            f'Image.data has {data.size} bytes, expected step * height = {step * h}')
    big = bool(msg.is_bigendian) and dtype.itemsize > 1
    view_dtype = dtype.newbyteorder('>' if big else '<')
    shape = (h, w) if ch == 1 else (h, w, ch)
    strides = (step, pixel) if ch == 1 else (step, pixel, dtype.itemsize)
    if h == 0 or w == 0:
        return np.empty(shape, dtype)
    arr = np.ndarray(shape, view_dtype, buffer=data, strides=strides)
    if not view_dtype.isnative:
        arr = arr.astype(dtype)
    return arr


def _cv2():
    try:
        import cv2
    except ImportError:  # numpy fallback below, ~30x slower for channel swaps
        return None
    return cv2


def image_to_rgb(msg) -> np.ndarray:
    """uint8 RGB (H,W,3) from any colour or mono encoding (rgb8, bgr8, rgba8, bgra8,
    mono8, mono16, rgb16/bgr16/rgba16/bgra16, 8UC1 as mono, 8UC3 taken as RGB like
    cv_bridge passes it through). 16-bit values are scaled to 8 bit by ``v >> 8``.
    rgb8/8UC3 come back as a view of the message; others as a new array."""
    dtype, ch, order = encoding_info(msg.encoding)
    if order is None:
        if dtype == np.uint8 and ch == 1:
            order = 'mono'
        elif dtype == np.uint8 and ch == 3:
            order = 'rgb'
        else:
            raise MessageFormatError(
                f'Image.encoding is {msg.encoding!r}, expected a colour or mono encoding '
                '(rgb8, bgr8, rgba8, bgra8, mono8, mono16, 8UC1, 8UC3); use '
                'depth_to_metres for depth images')
    arr = image_to_numpy(msg)
    if arr.dtype != np.uint8:
        arr = (arr >> 8).astype(np.uint8)
    if order == 'rgb':
        return arr
    cv2 = _cv2()
    if cv2 is not None and arr.size:
        code = {'bgr': cv2.COLOR_BGR2RGB, 'rgba': cv2.COLOR_RGBA2RGB,
                'bgra': cv2.COLOR_BGRA2RGB, 'mono': cv2.COLOR_GRAY2RGB}[order]
        return cv2.cvtColor(arr, code)
    if order == 'mono':
        return np.repeat(arr[..., None], 3, axis=2)
    if order in ('bgr', 'bgra'):
        return np.ascontiguousarray(arr[..., 2::-1])
    return np.ascontiguousarray(arr[..., :3])


_MM = np.float32(0.001)


@functools.lru_cache(maxsize=1)
def _mm_table() -> np.ndarray:
    """float32 metres for every uint16 millimetre value, NaN for 0: one lookup per
    pixel is ~2x faster than convert, scale and mask."""
    table = np.arange(65536, dtype=np.float32) * _MM  # depth_image_proc's depth * 0.001f
    table[0] = np.nan
    return table


def depth_to_metres(msg) -> np.ndarray:
    """float32 (H,W) metres with NaN for invalid pixels, per REP 118:
    16UC1 in millimetres (0 invalid), 32FC1 in metres (NaN, Inf and <= 0 invalid)."""
    if msg.encoding not in ('16UC1', '32FC1'):
        raise MessageFormatError(
            f'Image.encoding is {msg.encoding!r}, expected 16UC1 (mm) or 32FC1 (m) '
            'for a depth image (REP 118)')
    raw = image_to_numpy(msg)
    if msg.encoding == '16UC1':
        return np.take(_mm_table(), raw)
    out = np.array(raw, dtype=np.float32, copy=True)
    with np.errstate(invalid='ignore'):
        bad = ~(out > 0) | np.isinf(out)
    out[bad] = np.nan
    return out


def numpy_to_image(array, encoding: str, header=None, cls=None):
    """sensor_msgs/Image of class ``cls`` (None: rclpy's; or a rosbags class/Typestore)
    from an (H,W) or (H,W,C) array whose dtype matches ``encoding``.
    step = width * pixel size; data in native byte order (is_bigendian set to match)."""
    try:
        dtype, ch, _ = encoding_info(encoding)
    except MessageFormatError as e:
        raise ValueError(str(e).replace('Image.encoding is', 'encoding')) from None
    arr = np.asarray(array)
    if arr.dtype.newbyteorder('=') != dtype:
        raise ValueError(f'array dtype is {arr.dtype}, expected {dtype} for encoding {encoding!r}')
    if arr.ndim == 3 and ch == 1 and arr.shape[2] == 1:
        arr = arr[..., 0]
    want = 2 if ch == 1 else 3
    if arr.ndim != want or (ch > 1 and arr.shape[2] != ch):
        expected = '(H,W)' if ch == 1 else f'(H,W,{ch})'
        raise ValueError(f'array shape is {arr.shape}, expected {expected} for encoding {encoding!r}')
    if not arr.dtype.isnative:
        arr = arr.astype(dtype)
    target = resolve_target(cls, 'sensor_msgs/msg/Image')
    h, w = arr.shape[:2]
    return build(
        target,
        header=coerce_header(header, target),
        height=h, width=w, encoding=encoding,
        is_bigendian=int(_NATIVE_BIG),
        step=w * dtype.itemsize * ch,
        data=to_uint8_field(arr, target))
