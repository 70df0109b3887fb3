"""Message classes, headers, stamps and fast uint8[] fields, for rclpy and rosbags alike.

Every builder in ``msg_adapters`` takes the target class ``cls``. Nested classes
(std_msgs/Header, builtin_interfaces/Time, sensor_msgs/PointField, ...) are found
*from that class*, so a message is built entirely of one family:

- rclpy (rosidl-generated) classes, e.g. ``sensor_msgs.msg.Image``: the nested type
  is imported from its package, ``importlib.import_module('std_msgs.msg').Header``.
- rosbags classes, e.g. ``typestore.types['sensor_msgs/msg/Image']``: dataclasses
  generated into a ``rosbags.typesys.stores.<distro>`` module; the nested type is
  the attribute ``std_msgs__msg__Header`` of that module (stock stores alias every
  type they contain). If it is not there (types registered from a bag), the stock
  ROS 2 Jazzy store is used: rosbags serialises duck-typed, so any class with the
  right fields works. A ``Typestore`` itself may be passed wherever a class is
  expected; its ``types`` are then used.

``cls=None`` means rclpy; rclpy's message packages are imported only then.

    >>> from msg_adapters import msg_class
    >>> Header = msg_class(typestore.types['sensor_msgs/msg/Image'], 'std_msgs/msg/Header')
    >>> PointField = msg_class(None, 'sensor_msgs/msg/PointField')   # rclpy's
"""

from __future__ import annotations

import array
import dataclasses
import functools
import importlib
import operator
import sys

import numpy as np

from .errors import MessageFormatError

RCLPY = 'rclpy'
ROSBAGS = 'rosbags'


def normalize_msgtype(msgtype: str) -> str:
    """'std_msgs/Header' or 'std_msgs/msg/Header' -> 'std_msgs/msg/Header'."""
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'message type {msgtype!r} is not of the form pkg/msg/Name')
    return '/'.join(parts)


def _is_typestore(obj) -> bool:
    return hasattr(obj, 'types') and hasattr(obj, 'serialize_cdr') and not isinstance(obj, type)


def family(like) -> str:
    """'rclpy' or 'rosbags' for a message class, a message instance or a Typestore."""
    if like is None:
        return RCLPY
    if _is_typestore(like):
        return ROSBAGS
    cls = like if isinstance(like, type) else type(like)
    if hasattr(cls, '__msgtype__') and dataclasses.is_dataclass(cls):
        return ROSBAGS
    if hasattr(cls, 'get_fields_and_field_types') and hasattr(cls, 'SLOT_TYPES'):
        return RCLPY
    raise TypeError(
        f'{cls.__module__}.{cls.__qualname__} is neither an rclpy nor a rosbags message class')


def msgtype_of(like) -> str:
    """'sensor_msgs/msg/Image' for an rclpy/rosbags message class or instance."""
    cls = like if isinstance(like, type) else type(like)
    if family(cls) == ROSBAGS:
        return normalize_msgtype(cls.__msgtype__)
    return f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'


@functools.lru_cache(maxsize=1)
def _default_typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def msg_class(like, msgtype: str):
    """The class of ``msgtype`` in the same family as ``like``.

    ``like``: None (rclpy), an rclpy or rosbags message class or instance, or a
    rosbags Typestore. ``msgtype``: 'pkg/msg/Name' or 'pkg/Name'.
    """
    msgtype = normalize_msgtype(msgtype)
    if like is None:
        return _rclpy_class(msgtype)
    if _is_typestore(like):
        try:
            return like.types[msgtype]
        except KeyError:
            raise TypeError(f'typestore has no type {msgtype!r}') from None
    cls = like if isinstance(like, type) else type(like)
    if family(cls) == RCLPY:
        return _rclpy_class(msgtype)
    return _rosbags_class(cls, msgtype)


def _rclpy_class(msgtype: str):
    pkg, _, name = msgtype.split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError):
        raise TypeError(f'no rclpy message class {msgtype!r} (is {pkg} installed?)') from None


def _rosbags_class(cls, msgtype: str):
    pyname = msgtype.replace('/', '__')
    if normalize_msgtype(cls.__msgtype__) == msgtype:
        return cls
    module = sys.modules.get(cls.__module__)
    # rosbags re-uses the module name 'rosbags.usertypes' for every register(); only
    # trust the module if it still holds this very class.
    if module is not None and getattr(module, cls.__name__, None) is cls:
        found = getattr(module, pyname, None)
        if found is not None:
            return found
    try:
        return _default_typestore().types[msgtype]
    except KeyError:
        raise TypeError(f'no rosbags message class {msgtype!r} next to {cls.__msgtype__}') from None


class MessageClasses:
    """All classes of one family: ``classes_like(cls)['std_msgs/msg/Header']``."""

    def __init__(self, like):
        self.like = like
        self.family = family(like)

    def __getitem__(self, msgtype: str):
        return msg_class(self.like, msgtype)

    get = __getitem__

    def __repr__(self):
        return f'MessageClasses({self.family})'


def classes_like(like) -> MessageClasses:
    """A lookup of message classes in the family of ``like`` (see ``msg_class``)."""
    return MessageClasses(like)


def resolve_target(cls, msgtype: str):
    """The class to build for a builder expecting ``msgtype``.

    ``cls`` may be None (rclpy), the class itself, or a rosbags Typestore.
    A class of another type is an error: it usually means arguments got swapped.
    """
    msgtype = normalize_msgtype(msgtype)
    if cls is None or _is_typestore(cls):
        return msg_class(cls, msgtype)
    if not isinstance(cls, type):
        raise TypeError(f'cls must be a message class or a rosbags Typestore, got {cls!r}')
    got = msgtype_of(cls)
    if got != msgtype:
        raise TypeError(f'cls is {got}, expected {msgtype}')
    return cls


def field_names(cls) -> tuple[str, ...]:
    """Field names of a message class of either family, in definition order."""
    if family(cls) == ROSBAGS:
        return tuple(f.name for f in dataclasses.fields(cls))
    return tuple(cls.get_fields_and_field_types())


# ---- stamps and headers ---------------------------------------------------------

_NS = 1_000_000_000


def stamp_to_ns(stamp) -> int:
    """Integer nanoseconds from a builtin_interfaces/Time (either family), a Header or
    a stamped message (uses ``.header.stamp``), an rclpy.time.Time, or an int."""
    if isinstance(stamp, (int, np.integer)) and not isinstance(stamp, bool):
        return int(stamp)
    if hasattr(stamp, 'sec') and hasattr(stamp, 'nanosec'):
        sec, nsec = int(stamp.sec), int(stamp.nanosec)
        if not 0 <= nsec < _NS:
            raise MessageFormatError(f'Time.nanosec is {nsec}, expected 0 <= nanosec < 1e9')
        return sec * _NS + nsec
    if hasattr(stamp, 'stamp'):
        return stamp_to_ns(stamp.stamp)
    if hasattr(stamp, 'header'):
        return stamp_to_ns(stamp.header)
    if hasattr(stamp, 'nanoseconds'):  # rclpy.time.Time
        return int(stamp.nanoseconds)
    raise TypeError(f'cannot read a stamp from {type(stamp).__name__}')


def ns_to_stamp(ns: int, cls=None):
    """builtin_interfaces/Time for integer nanoseconds (floor division, so negative
    stamps keep 0 <= nanosec < 1e9). ``cls``: the Time class or any class/Typestore
    of the wanted family (None: rclpy)."""
    Time = msg_class(cls, 'builtin_interfaces/msg/Time')
    sec, nsec = divmod(int(ns), _NS)
    if not -2**31 <= sec < 2**31:
        raise ValueError(f'stamp {ns} ns does not fit Time.sec (int32)')
    return Time(sec=sec, nanosec=nsec)


def make_header(stamp_ns: int = 0, frame_id: str = '', cls=None):
    """std_msgs/Header of the family of ``cls`` (any class/instance/Typestore; None: rclpy)."""
    Header = msg_class(cls, 'std_msgs/msg/Header')
    return Header(stamp=ns_to_stamp(stamp_ns, Header), frame_id=str(frame_id))


def coerce_header(header, cls):
    """``header`` as a Header of ``cls``'s family: used as is (shared, not copied) when
    it already is one, else copied field by field (e.g. rosbags header into rclpy)."""
    Header = msg_class(cls, 'std_msgs/msg/Header')
    if header is None:
        return make_header(0, '', Header)
    if isinstance(header, Header):
        return header
    if not (hasattr(header, 'stamp') and hasattr(header, 'frame_id')):
        raise TypeError(f'header must be a std_msgs/Header, got {type(header).__name__}')
    return make_header(stamp_to_ns(header.stamp), header.frame_id, Header)


# ---- integer fields --------------------------------------------------------------

def uint_field(value, what: str, bits: int = 32) -> int:
    """An unsigned message field as a Python int, checked against its ROS type's range.

    rclpy does not range-check fields by default and rosbags never does, so a hand-made
    message can carry -1 or 2**70 where the wire format allows only uint32; such sizes
    would reach numpy as negative or overflowing dimensions."""
    try:
        v = operator.index(value)
    except TypeError:
        raise MessageFormatError(f'{what} is {value!r}, expected an integer') from None
    if not 0 <= v < 1 << bits:
        raise MessageFormatError(f'{what} is {v}, expected 0 .. 2**{bits} - 1 (uint{bits})')
    return v


# ---- uint8[] fields ---------------------------------------------------------------

def as_uint8(data, what: str = 'data') -> np.ndarray:
    """1-D uint8 view of a message's uint8[] field: array.array (rclpy), ndarray
    (rosbags), bytes/bytearray/memoryview; lists are copied."""
    try:
        if isinstance(data, np.ndarray):
            if not data.flags.c_contiguous:
                data = np.ascontiguousarray(data)  # a hand-made strided view; never from a reader
            if data.dtype != np.uint8 or data.ndim != 1:
                data = data.reshape(-1).view(np.uint8)
            return data
        if isinstance(data, (bytes, bytearray, memoryview, array.array)):
            return np.frombuffer(data, dtype=np.uint8)
        return np.asarray(data, dtype=np.uint8).reshape(-1)
    except (TypeError, ValueError, OverflowError) as e:  # e.g. [300], an object array
        raise MessageFormatError(f'{what} is not a uint8 sequence: {e}') from None


def uint8_buffer(nbytes: int, like) -> tuple[object, np.ndarray]:
    """A zero-filled buffer for a uint8[] field of ``like``'s family and a writable
    1-D uint8 numpy view of it: fill the view, then hand the buffer to ``set_uint8``.

    For rclpy it is an ``array.array('B')`` (what rosidl stores and serialises with a
    memcpy); assigning a numpy array to an rclpy uint8[] field instead iterates
    element by element (~60 ms per MB). For rosbags it is the numpy array itself.
    """
    if family(like) == RCLPY:
        buf = array.array('B', [0]) * nbytes  # fastest way to a zeroed array.array
        return buf, np.frombuffer(buf, dtype=np.uint8)
    arr = np.zeros(nbytes, dtype=np.uint8)
    return arr, arr


def to_uint8_field(src, like):
    """Copy an array (any dtype) or bytes-like into a uint8[] value for ``like``'s family."""
    if isinstance(src, np.ndarray):
        src = np.ascontiguousarray(src).reshape(-1).view(np.uint8)
    if family(like) == RCLPY:
        buf = array.array('B')
        buf.frombytes(src)  # one memcpy through the buffer protocol
        return buf
    if isinstance(src, np.ndarray):
        return src.copy()
    return np.frombuffer(src, dtype=np.uint8).copy()


def set_uint8(msg, name: str, buf) -> None:
    """Store ``buf`` (from ``uint8_buffer``/``to_uint8_field``) in ``msg.<name>``
    without another copy where the class allows it."""
    slot = '_' + name
    if family(msg) == RCLPY and slot in getattr(type(msg), '__slots__', ()):
        # rosidl's setter re-copies the array.array when field checks are off (the
        # default); its private slot holds exactly what the setter would store.
        setattr(msg, slot, buf)
    else:
        setattr(msg, name, buf)


def build(cls, **fields):
    """Instantiate a message of either family. ``array.array('B')`` values are stored
    in their uint8[] fields without the copies rclpy's constructor would make."""
    if family(cls) != RCLPY:
        return cls(**fields)
    raw = {k: fields.pop(k) for k in list(fields)
           if isinstance(fields[k], array.array) and fields[k].typecode == 'B'}
    msg = cls(**fields)
    for name, buf in raw.items():
        set_uint8(msg, name, buf)
    return msg
