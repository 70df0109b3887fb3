"""sensor_msgs/CompressedImage <-> numpy: image_transport's ``compressed`` (jpeg, png) and
``compressedDepth`` (png) formats, decoded with OpenCV.

Decoders return what the raw adapters return for the same picture: `compressed_to_rgb` the
uint8 RGB (H,W,3) of `image_to_rgb`, `compressed_depth_to_metres` the float32 metres (NaN
invalid) of `depth_to_metres`, `compressed_depth_to_numpy` the 16UC1 (uint16 mm) or 32FC1
(float32 m) array of `image_to_numpy`. A payload that does not decode raises
`MessageFormatError` naming the field and what is wrong.

compressedDepth (compressed_depth_image_transport): ``format`` is ``"<encoding>;
compressedDepth png"`` (``"<encoding>; compressedDepth"`` and a bare ``"<encoding>"`` are
older spellings of the same); ``data`` is a 12-byte header (int32 compression format, then
float32 depthQuantA, depthQuantB, little-endian as the publisher's machine wrote them) and a
PNG. 16UC1: the PNG is the 16-bit millimetres, 0 invalid. 32FC1: the PNG is quantised
inverse depth, ``depth = depthQuantA / (value - depthQuantB)``, 0 invalid. The ``rvl``
variant is not supported (MessageFormatError).

The encoders (`numpy_to_compressed_image`, `numpy_to_compressed_depth`) write the same
formats, with the publisher plugins' defaults, for tests and for converting bags.
"""

from __future__ import annotations

import re
import struct

import numpy as np

from .classes import as_uint8, build, coerce_header, resolve_target, to_uint8_field
from .errors import MessageFormatError

__all__ = [
    'COMPRESSED_DEPTH_HEADER',
    'compressed_depth_to_metres',
    'compressed_depth_to_numpy',
    'compressed_to_rgb',
    'is_compressed',
    'numpy_to_compressed_depth',
    'numpy_to_compressed_image',
]

# int32 compressionFormat, float32 depthParam[2]
COMPRESSED_DEPTH_HEADER = struct.Struct('<iff')
INV_DEPTH = 0            # compressionFormat of every compressedDepth publisher
DEPTH_MAX = 10.0         # compressed_depth_image_transport's defaults (m)
DEPTH_QUANTIZATION = 100.0

_TOKEN = re.compile(r'\b(jpeg|jpg|png)\b', re.IGNORECASE)


def _cv2():
    import cv2
    return cv2


def is_compressed(msg) -> bool:
    """True for a sensor_msgs/CompressedImage (either family), False for an Image."""
    return hasattr(msg, 'format') and not hasattr(msg, 'encoding')


def _format(msg, what='CompressedImage.format'):
    fmt = msg.format
    if not isinstance(fmt, str):
        raise MessageFormatError(f'{what} is {fmt!r}, expected a string')
    return fmt


def _imdecode(payload, what, fmt):
    cv2 = _cv2()
    if payload.size == 0:
        raise MessageFormatError(f'{what} is empty, expected a {fmt} image')
    # OpenCV's own warnings about a bad payload (one line on stderr per message, unthrottled)
    # are silenced while decoding: the MessageFormatError says it, and callers rate-limit.
    logging = getattr(getattr(cv2, 'utils', None), 'logging', None)
    level = logging.getLogLevel() if logging is not None else None
    if level is not None and level > logging.LOG_LEVEL_ERROR:
        logging.setLogLevel(logging.LOG_LEVEL_ERROR)
    try:
        img = cv2.imdecode(payload, cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        raise MessageFormatError(
            f'{what} ({payload.size} bytes) is not a decodable {fmt} image: '
            f'{str(exc).strip().splitlines()[-1]}') from None
    finally:
        if level is not None and level > logging.LOG_LEVEL_ERROR:
            logging.setLogLevel(level)
    if img is None or img.size == 0:
        head = bytes(payload[:8]).hex()
        raise MessageFormatError(
            f'{what} ({payload.size} bytes, starting {head}) is not a decodable {fmt} image')
    return img


def compressed_to_rgb(msg) -> np.ndarray:
    """uint8 RGB (H,W,3) of a ``compressed`` CompressedImage (jpeg or png; colour, grey,
    with alpha, 8 or 16 bit: 16-bit values are scaled by ``v >> 8`` as `image_to_rgb`)."""
    cv2 = _cv2()
    fmt = _format(msg)
    if 'compresseddepth' in fmt.lower():
        raise MessageFormatError(
            f'CompressedImage.format is {fmt!r}: a compressedDepth depth image, expected a '
            'colour image (jpeg or png)')
    m = _TOKEN.search(fmt)
    if m is None:
        raise MessageFormatError(
            f'CompressedImage.format is {fmt!r}, expected jpeg or png (e.g. '
            "'jpeg', 'rgb8; jpeg compressed bgr8')")
    kind = 'jpeg' if m.group(1).lower() in ('jpeg', 'jpg') else 'png'
    img = _imdecode(as_uint8(msg.data, 'CompressedImage.data'), 'CompressedImage.data', kind)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise MessageFormatError(
            f'CompressedImage.data decodes to {img.dtype} pixels, expected 8 or 16 bit')
    if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
        return cv2.cvtColor(img.reshape(img.shape[:2]), cv2.COLOR_GRAY2RGB)
    if img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    raise MessageFormatError(
        f'CompressedImage.data decodes to {img.shape[2]} channels, expected 1, 3 or 4')


def _depth_format(fmt):
    """(encoding, compression) of a compressedDepth ``format``."""
    encoding, sep, rest = fmt.partition(';')
    encoding = encoding.strip()
    compression = 'png'
    if sep:
        rest = rest.strip()
        if rest in ('compressedDepth', 'compressedDepth png'):
            compression = 'png'
        elif rest == 'compressedDepth rvl':
            compression = 'rvl'
        else:
            raise MessageFormatError(
                f'CompressedImage.format is {fmt!r}, expected "16UC1; compressedDepth png" '
                'or "32FC1; compressedDepth png" (compressed_depth_image_transport)')
    if encoding not in ('16UC1', '32FC1'):
        raise MessageFormatError(
            f'CompressedImage.format is {fmt!r}: depth encoding {encoding!r}, expected '
            '16UC1 (mm) or 32FC1 (m) (REP 118)')
    if compression == 'rvl':
        raise MessageFormatError(
            f'CompressedImage.format is {fmt!r}: rvl compression is not supported, expected '
            'png (the publisher\'s format parameter)')
    return encoding, compression


def compressed_depth_to_numpy(msg) -> np.ndarray:
    """The depth of a compressedDepth CompressedImage as `image_to_numpy` returns the raw
    image: uint16 (H,W) millimetres for 16UC1 (0 invalid), float32 (H,W) metres for 32FC1
    (NaN invalid)."""
    encoding, _ = _depth_format(_format(msg))
    data = as_uint8(msg.data, 'CompressedImage.data')
    n = COMPRESSED_DEPTH_HEADER.size
    if data.size <= n:
        raise MessageFormatError(
            f'CompressedImage.data has {data.size} bytes, expected a {n}-byte compressedDepth '
            'header and a PNG after it')
    _, quant_a, quant_b = COMPRESSED_DEPTH_HEADER.unpack(bytes(data[:n]))
    png = _imdecode(data[n:], f'CompressedImage.data after the {n}-byte header', 'png')
    if png.dtype != np.uint16 or png.ndim != 2:
        raise MessageFormatError(
            f'CompressedImage.data holds a {png.dtype} PNG with '
            f'{1 if png.ndim == 2 else png.shape[2]} channel(s), expected 16-bit single channel '
            'for compressedDepth')
    if encoding == '16UC1':
        return png
    if not (np.isfinite(quant_a) and np.isfinite(quant_b) and quant_a > 0):
        raise MessageFormatError(
            f'CompressedImage.data header has depthQuantA {quant_a}, depthQuantB {quant_b}, '
            'expected finite numbers with depthQuantA > 0 for 32FC1')
    v = png.astype(np.float32)
    with np.errstate(divide='ignore', invalid='ignore'):
        depth = np.float32(quant_a) / (v - np.float32(quant_b))
    depth[(png == 0) | ~(depth > 0) | ~np.isfinite(depth)] = np.nan
    return depth


def compressed_depth_to_metres(msg) -> np.ndarray:
    """float32 (H,W) metres with NaN for invalid pixels, like `depth_to_metres`."""
    raw = compressed_depth_to_numpy(msg)
    if raw.dtype == np.uint16:
        from .image import _mm_table
        return np.take(_mm_table(), raw)
    return raw


# -- encoders ---------------------------------------------------------------------------------

def numpy_to_compressed_image(array, encoding='rgb8', format='jpeg', quality=95, header=None,
                              cls=None):
    """sensor_msgs/CompressedImage (``cls``: None for rclpy's, or a rosbags class/Typestore)
    of an rgb8 (H,W,3), bgr8 (H,W,3) or mono8 (H,W) uint8 array, as image_transport's
    ``compressed`` publisher writes it: format ``"<encoding>; jpeg compressed bgr8"`` (or
    png, mono8 for grey)."""
    cv2 = _cv2()
    arr = np.asarray(array)
    if format not in ('jpeg', 'png'):
        raise ValueError(f'format {format!r}: expected jpeg or png')
    if arr.dtype != np.uint8:
        raise ValueError(f'array dtype is {arr.dtype}, expected uint8')
    if encoding == 'mono8' and arr.ndim == 2:
        img, target = arr, 'mono8'
    elif encoding in ('rgb8', 'bgr8') and arr.ndim == 3 and arr.shape[2] == 3:
        img = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR) if encoding == 'rgb8' else arr
        target = 'bgr8'
    else:
        raise ValueError(f'array shape {arr.shape} with encoding {encoding!r}: expected '
                         'rgb8/bgr8 (H,W,3) or mono8 (H,W)')
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if format == 'jpeg' else \
        [cv2.IMWRITE_PNG_COMPRESSION, 1]
    ok, buf = cv2.imencode('.jpg' if format == 'jpeg' else '.png', img, params)
    if not ok:
        raise ValueError(f'OpenCV could not encode the image as {format}')
    target_cls = resolve_target(cls, 'sensor_msgs/msg/CompressedImage')
    return build(target_cls, header=coerce_header(header, target_cls),
                 format=f'{encoding}; {format} compressed {target}',
                 data=to_uint8_field(buf.reshape(-1), target_cls))


def numpy_to_compressed_depth(depth, encoding, depth_max=DEPTH_MAX,
                              depth_quantization=DEPTH_QUANTIZATION, header=None, cls=None):
    """compressedDepth CompressedImage of a depth image, as compressed_depth_image_transport
    writes it: 16UC1 uint16 (H,W) mm (values above ``depth_max`` m become 0) or 32FC1
    float32 (H,W) m, quantised as inverse depth with depthQuantA = q (q + 1), depthQuantB =
    1 - depthQuantA / depth_max for q = ``depth_quantization`` (depth >= depth_max, <= 0,
    NaN, or too near for 16 bits become 0, invalid)."""
    cv2 = _cv2()
    arr = np.asarray(depth)
    header_a = header_b = 0.0
    if encoding == '16UC1':
        if arr.dtype != np.uint16 or arr.ndim != 2:
            raise ValueError(f'array {arr.dtype} {arr.shape}: expected uint16 (H,W) for 16UC1')
        img = arr.copy()
        img[img > np.uint16(min(65535, int(depth_max * 1000.0)))] = 0
    elif encoding == '32FC1':
        if arr.dtype != np.float32 or arr.ndim != 2:
            raise ValueError(f'array {arr.dtype} {arr.shape}: expected float32 (H,W) for 32FC1')
        z0 = np.float32(depth_quantization)
        header_a = np.float32(z0 * (z0 + np.float32(1.0)))
        header_b = np.float32(np.float32(1.0) - header_a / np.float32(depth_max))
        with np.errstate(divide='ignore', invalid='ignore'):
            inv = header_a / arr + header_b
            ok = (arr < np.float32(depth_max)) & (arr > 0) & (inv < 65536)
        img = np.zeros(arr.shape, np.uint16)
        img[ok] = inv[ok].astype(np.uint16)   # truncated, as the C++ float -> ushort
    else:
        raise ValueError(f'encoding {encoding!r}: expected 16UC1 or 32FC1')
    ok, buf = cv2.imencode('.png', img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ValueError('OpenCV could not encode the depth as png')
    payload = COMPRESSED_DEPTH_HEADER.pack(INV_DEPTH, float(header_a), float(header_b)) + \
        buf.tobytes()
    target_cls = resolve_target(cls, 'sensor_msgs/msg/CompressedImage')
    return build(target_cls, header=coerce_header(header, target_cls),
                 format=f'{encoding}; compressedDepth png',
                 data=to_uint8_field(payload, target_cls))
