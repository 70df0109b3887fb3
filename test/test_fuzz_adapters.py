"""msg_adapters under random and adversarial messages (property-based, hypothesis).

Every reader either returns the right answer, checked against a reference decoding written
here from the message definitions, or raises ``MessageFormatError``: never another exception,
never a result for a message that breaks its own contract (e.g. ``len(data) != step * height``),
and never more memory than a small multiple of the message's real data (traced with
tracemalloc), however large the sizes it declares. Messages come in three forms, all used by
the product: rclpy objects (field checks off, so any value fits, as in rclpy's default), rosbags
objects, and rosbags objects that went through CDR bytes (what the bag replay reads).

Deterministic: fixed example counts, ``derandomize=True``, no example database.
``MAGP_FUZZ_EXAMPLES=N`` scales every property; ``bench/fuzz_report.py`` runs them with more
examples and prints the cases tried per property.
"""

import array
import collections
import math
import os
import tracemalloc

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from rosbags.typesys import Stores, get_typestore

import msg_adapters as ma

EXAMPLES = int(os.environ.get('MAGP_FUZZ_EXAMPLES', '200'))
FUZZ = settings(max_examples=EXAMPLES, derandomize=True, database=None, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
                print_blob=False)
ROUNDTRIP = settings(FUZZ, max_examples=max(1, EXAMPLES // 2))

# property -> Counter of outcomes ('decoded', 'refused', ...); bench/fuzz_report.py prints it.
CASES = collections.defaultdict(collections.Counter)

TS = get_typestore(Stores.ROS2_JAZZY)
FAMILIES = ('rclpy', 'rosbags', 'cdr')
# A reader may use this much memory: a small multiple of the data it was given, plus a fixed
# allowance (lookup tables, numpy's bookkeeping). A size taken from a declared field instead
# of the data shows up as gigabytes here.
MEMORY_FACTOR = 64
MEMORY_SLACK = 4 << 20  # also covers one-time imports (cv2, rclpy classes) on a first call

U32 = 1 << 32
ADVERSARIAL_INTS = [-1, -2**31, 2**31 - 1, 2**31, U32 - 1, U32, 2**40, 2**63, 2**64 + 3]
NAN, INF = float('nan'), float('inf')
SPECIAL_FLOATS = [0.0, -0.0, NAN, INF, -INF, 5e-324, 1e-45, -1.0, 0.5, 1.0, 3.4e38, 1e308]


def sizes(small=6):
    """Mostly small sizes, sometimes values that are negative or overflow uint32 / intp."""
    s = st.integers(0, small)
    return st.one_of(s, s, s, st.sampled_from(ADVERSARIAL_INTS))


# ---- building messages of each family ------------------------------------------------------

def _via_cdr(msg):
    """The message as the bag replay gets it: CDR bytes deserialised by rosbags (arrays are
    views into the byte buffer, possibly unaligned). Values the wire cannot carry (-1 in a
    uint32) cannot be serialised: such a message stays an object."""
    try:
        raw = TS.serialize_cdr(msg, msg.__msgtype__)
    except Exception:  # noqa: BLE001 - struct.error, OverflowError...: not representable
        return msg
    return TS.deserialize_cdr(raw, msg.__msgtype__)


def _rclpy(msgtype, **fields):
    cls = ma.msg_class(None, msgtype)
    return cls(check_fields=False, **fields)


def _header(fam):
    if fam == 'rclpy':
        from std_msgs.msg import Header
        return Header(frame_id='cam')
    return ma.make_header(0, 'cam', TS)


def make_image(fam, f):
    kw = dict(height=f['height'], width=f['width'], encoding=f['encoding'],
              is_bigendian=f['is_bigendian'], step=f['step'])
    if fam == 'rclpy':
        return _rclpy('sensor_msgs/msg/Image', header=_header(fam),
                      data=array.array('B', f['data']), **kw)
    msg = TS.types['sensor_msgs/msg/Image'](header=_header(fam),
                                            data=np.frombuffer(f['data'], np.uint8).copy(), **kw)
    return _via_cdr(msg) if fam == 'cdr' else msg


def make_camera_info(fam, f):
    roi = dict(x_offset=f['roi'][0], y_offset=f['roi'][1], width=f['roi'][2],
               height=f['roi'][3], do_rectify=False)
    kw = dict(height=f['height'], width=f['width'], distortion_model=f['model'],
              binning_x=f['binning'][0], binning_y=f['binning'][1])
    if fam == 'rclpy':
        return _rclpy('sensor_msgs/msg/CameraInfo', header=_header(fam),
                      roi=_rclpy('sensor_msgs/msg/RegionOfInterest', **roi),
                      d=array.array('d', f['d']), k=np.array(f['k']), r=np.eye(3).ravel(),
                      p=np.array(f['p']), **kw)
    msg = TS.types['sensor_msgs/msg/CameraInfo'](
        header=_header(fam), roi=TS.types['sensor_msgs/msg/RegionOfInterest'](**roi),
        d=np.array(f['d'], np.float64), k=np.array(f['k'], np.float64),
        r=np.eye(3).ravel(), p=np.array(f['p'], np.float64), **kw)
    return _via_cdr(msg) if fam == 'cdr' else msg


def make_cloud(fam, f):
    kw = dict(height=f['height'], width=f['width'], is_bigendian=f['is_bigendian'],
              point_step=f['point_step'], row_step=f['row_step'], is_dense=False)
    if fam == 'rclpy':
        fields = [_rclpy('sensor_msgs/msg/PointField', **pf) for pf in f['fields']]
        return _rclpy('sensor_msgs/msg/PointCloud2', header=_header(fam), fields=fields,
                      data=array.array('B', f['data']), **kw)
    PointField = TS.types['sensor_msgs/msg/PointField']
    msg = TS.types['sensor_msgs/msg/PointCloud2'](
        header=_header(fam), fields=[PointField(**pf) for pf in f['fields']],
        data=np.frombuffer(f['data'], np.uint8).copy(), **kw)
    return _via_cdr(msg) if fam == 'cdr' else msg


POSE_KINDS = ('geometry_msgs/msg/Pose', 'geometry_msgs/msg/PoseStamped',
              'geometry_msgs/msg/Transform', 'geometry_msgs/msg/TransformStamped',
              'geometry_msgs/msg/PoseWithCovarianceStamped')


def make_pose(fam, kind, t, q):
    def new(msgtype, **kw):
        if fam == 'rclpy':
            return _rclpy(msgtype, **kw)
        return TS.types[msgtype](**kw)

    quat = new('geometry_msgs/msg/Quaternion', x=q[0], y=q[1], z=q[2], w=q[3])
    if 'Transform' in kind:
        inner = new('geometry_msgs/msg/Transform', rotation=quat,
                    translation=new('geometry_msgs/msg/Vector3', x=t[0], y=t[1], z=t[2]))
    else:
        inner = new('geometry_msgs/msg/Pose', orientation=quat,
                    position=new('geometry_msgs/msg/Point', x=t[0], y=t[1], z=t[2]))
    if kind.endswith('/Pose') or kind.endswith('/Transform'):
        msg = inner
    elif kind.endswith('TransformStamped'):
        msg = new(kind, header=_header(fam), child_frame_id='c', transform=inner)
    elif kind.endswith('PoseStamped'):
        msg = new(kind, header=_header(fam), pose=inner)
    else:
        cov = new('geometry_msgs/msg/PoseWithCovariance', pose=inner,
                  covariance=np.zeros(36))
        msg = new(kind, header=_header(fam), pose=cov)
    return _via_cdr(msg) if fam == 'cdr' else msg


# ---- calling a reader ------------------------------------------------------------------------

def attempt(fn, *args, nbytes=0):
    """('decoded', result) or ('refused', MessageFormatError); any other exception fails the
    property. Checks the peak memory traced during the call."""
    started = not tracemalloc.is_tracing()
    if started:
        tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        before = tracemalloc.get_traced_memory()[0]
        try:
            out = ('decoded', fn(*args))
        except ma.MessageFormatError as exc:
            assert str(exc), 'a MessageFormatError must say what is wrong'
            out = ('refused', exc)
        peak = tracemalloc.get_traced_memory()[1] - before
    finally:
        if started:
            tracemalloc.stop()
    limit = MEMORY_FACTOR * nbytes + MEMORY_SLACK
    assert peak <= limit, f'{fn.__name__} used {peak} bytes for {nbytes} bytes of data'
    return out


def record(prop, outcome):
    CASES[prop][outcome] += 1


def run_property(name, prop, *outcomes):
    """Run a hypothesis property; check that each listed outcome occurred in at least 1 in 20
    cases (a generator that never reached the success path would pass vacuously)."""
    CASES.pop(name, None)
    tracemalloc.start()
    try:
        prop()
    finally:
        tracemalloc.stop()
    got = CASES[name]
    need = max(1, EXAMPLES // 20)
    for outcome in outcomes:
        assert got[outcome] >= need, f'{name}: {dict(got)}, expected >= {need} {outcome!r}'
    return got


def same(a, b):
    """Equal shape, dtype and values (NaN equal to NaN)."""
    assert a.shape == b.shape, (a.shape, b.shape)
    assert a.dtype == b.dtype, (a.dtype, b.dtype)
    if a.dtype.kind == 'f':
        assert np.array_equal(a, b, equal_nan=True)
    else:
        assert np.array_equal(a, b)


# ---- sensor_msgs/Image -----------------------------------------------------------------------

# Written from REP 104 / sensor_msgs image_encodings.hpp, independently of msg_adapters.
REF_NAMED = {'rgb8': ('u1', 3), 'rgba8': ('u1', 4), 'bgr8': ('u1', 3), 'bgra8': ('u1', 4),
             'mono8': ('u1', 1), 'mono16': ('u2', 1), 'rgb16': ('u2', 3), 'rgba16': ('u2', 4),
             'bgr16': ('u2', 3), 'bgra16': ('u2', 4)}
REF_GENERIC = {'8U': 'u1', '8S': 'i1', '16U': 'u2', '16S': 'i2', '32S': 'i4', '32F': 'f4',
               '64F': 'f8'}
REF_ENCODINGS = dict(REF_NAMED)
REF_ENCODINGS.update({f'{d}C{c}': (t, c) for d, t in REF_GENERIC.items() for c in (1, 2, 3, 4)})
ODD_ENCODINGS = ['', 'RGB8', 'rgb', 'bayer_rggb8', 'yuv422', 'nv21', '8UC', '8UC0', '8UC5',
                 '16FC1', ' 32FC1', '32FC1 ', '32FC1\n', '8UC1\n', '16UC1\x00', 'mono8\n',
                 'jpeg', '16UC1; compressedDepth']


def _fill(seed, n, dtype, big, mode):
    """n bytes: random, or special values of ``dtype`` (NaN, Inf, extremes) in the byte order."""
    rng = np.random.default_rng(seed)
    if mode == 'random' or dtype is None:
        return rng.integers(0, 256, n, dtype=np.uint8).tobytes()
    dt = np.dtype(dtype).newbyteorder('>' if big else '<')
    count = -(-n // dt.itemsize)
    if dt.kind == 'f':
        vals = np.array(SPECIAL_FLOATS)[rng.integers(0, len(SPECIAL_FLOATS), count)]
        with np.errstate(over='ignore'):
            arr = vals.astype(dt)
    else:
        info = np.iinfo(dt)
        arr = np.array([0, 1, info.max, info.min, 1000, 65535 % (info.max + 1)],
                       dtype=np.int64)[rng.integers(0, 6, count)].astype(dt)
    return arr.tobytes()[:n]


@st.composite
def image_fields(draw, encodings=None):
    enc = draw(encodings if encodings is not None else st.one_of(st.sampled_from(sorted(REF_ENCODINGS)),
                                      st.sampled_from(sorted(REF_ENCODINGS)),
                                      st.sampled_from(ODD_ENCODINGS),
                                      st.text(max_size=6)))
    h, w = draw(sizes()), draw(sizes())
    dtype, ch = REF_ENCODINGS.get(enc, (None, draw(st.integers(1, 4))))
    pixel = ch * (np.dtype(dtype).itemsize if dtype else 1)
    row = w * pixel
    kind = draw(st.sampled_from(['exact', 'exact', 'exact', 'padded', 'short', 'any']))
    step = {'exact': row, 'padded': row + draw(st.integers(1, 9)),
            'short': row - draw(st.integers(1, pixel)), 'any': draw(sizes(64))}[kind]
    declared = step * h
    kind = draw(st.sampled_from(['exact', 'exact', 'exact', 'exact', 'short', 'long', 'any']))
    if 0 <= declared <= 4096 and kind != 'any':
        n = declared + {'exact': 0, 'short': -draw(st.integers(1, 8)),
                        'long': draw(st.integers(1, 8))}[kind]
    else:
        n = draw(st.integers(0, 64))
    big = draw(st.sampled_from([0, 1, 0, 1, 2, 255]))
    mode = draw(st.sampled_from(['random', 'special']))
    data = _fill(draw(st.integers(0, U32 - 1)), max(n, 0), dtype, bool(big), mode)
    return dict(height=h, width=w, step=step, encoding=enc, is_bigendian=big, data=data)


def _in_u32(*values):
    return all(isinstance(v, int) and 0 <= v < U32 for v in values)


def ref_image(f):
    """The pixels of a well-formed Image as (H,W) / (H,W,C) native array; None if malformed."""
    enc = f['encoding']
    if not isinstance(enc, str) or enc not in REF_ENCODINGS:
        return None
    h, w, step, data = f['height'], f['width'], f['step'], f['data']
    if not _in_u32(h, w, step):
        return None
    dtype, ch = REF_ENCODINGS[enc]
    native = np.dtype(dtype)
    pixel = native.itemsize * ch
    if step < w * pixel or len(data) != step * h:
        return None
    shape = (h, w) if ch == 1 else (h, w, ch)
    if h == 0 or w == 0:
        return np.zeros(shape, native)
    wire = native.newbyteorder('>' if f['is_bigendian'] and native.itemsize > 1 else '<')
    rows = [np.frombuffer(data, wire, count=w * ch, offset=r * step) for r in range(h)]
    return np.stack(rows).reshape(shape).astype(native)


@FUZZ
@given(st.sampled_from(FAMILIES), image_fields())
def prop_image_to_numpy(fam, f):
    msg = make_image(fam, f)
    outcome, got = attempt(ma.image_to_numpy, msg, nbytes=len(f['data']))
    ref = ref_image(f)
    assert (outcome == 'decoded') == (ref is not None), (outcome, got)
    if ref is not None:
        same(np.asarray(got), ref)
        assert got.dtype.isnative
    record('image_to_numpy', outcome)


def test_image_to_numpy():
    run_property('image_to_numpy', prop_image_to_numpy, 'decoded', 'refused')


REF_ORDER = {'rgb8': 'rgb', 'rgba8': 'rgba', 'bgr8': 'bgr', 'bgra8': 'bgra', 'mono8': 'mono',
             'mono16': 'mono', 'rgb16': 'rgb', 'rgba16': 'rgba', 'bgr16': 'bgr',
             'bgra16': 'bgra', '8UC1': 'mono', '8UC3': 'rgb'}


def ref_rgb(f):
    px = ref_image(f)
    if px is None or f['encoding'] not in REF_ORDER:
        return None
    px = px if px.dtype == np.uint8 else (px >> 8).astype(np.uint8)
    order = REF_ORDER[f['encoding']]
    if order == 'mono':
        return np.repeat(px.reshape(px.shape[:2] + (1,)), 3, axis=2)
    return {'rgb': px, 'bgr': px[..., ::-1], 'rgba': px[..., :3],
            'bgra': px[..., 2::-1]}[order].copy()


@FUZZ
@given(st.sampled_from(FAMILIES), image_fields(st.one_of(
    st.sampled_from(sorted(REF_ORDER)), st.sampled_from(sorted(REF_ORDER)),
    st.sampled_from(sorted(REF_ENCODINGS)), st.sampled_from(ODD_ENCODINGS))))
def prop_image_to_rgb(fam, f):
    outcome, got = attempt(ma.image_to_rgb, make_image(fam, f), nbytes=len(f['data']))
    ref = ref_rgb(f)
    assert (outcome == 'decoded') == (ref is not None), (outcome, got)
    if ref is not None:
        same(np.asarray(got), ref)
    record('image_to_rgb', outcome)


def test_image_to_rgb():
    run_property('image_to_rgb', prop_image_to_rgb, 'decoded', 'refused')


DEPTH_ENCODINGS = st.one_of(st.sampled_from(['16UC1', '32FC1']), st.sampled_from(['16UC1', '32FC1']),
                            st.sampled_from(sorted(REF_ENCODINGS) + ODD_ENCODINGS))


def ref_depth(f):
    """REP 118: 16UC1 millimetres (0 invalid), 32FC1 metres (NaN, Inf, <= 0 invalid)."""
    px = ref_image(f)
    if px is None or f['encoding'] not in ('16UC1', '32FC1'):
        return None
    if f['encoding'] == '16UC1':
        m = px.astype(np.float32) * np.float32(0.001)
        m[px == 0] = np.nan
        return m
    m = px.astype(np.float32)
    with np.errstate(invalid='ignore'):
        m[~((m > 0) & np.isfinite(m))] = np.nan
    return m


@FUZZ
@given(st.sampled_from(FAMILIES), image_fields(DEPTH_ENCODINGS))
def prop_depth_to_metres(fam, f):
    outcome, got = attempt(ma.depth_to_metres, make_image(fam, f), nbytes=len(f['data']))
    ref = ref_depth(f)
    assert (outcome == 'decoded') == (ref is not None), (outcome, got)
    if ref is not None:
        same(np.asarray(got), ref)
    record('depth_to_metres', outcome)


def test_depth_to_metres():
    run_property('depth_to_metres', prop_depth_to_metres, 'decoded', 'refused')


# ---- sensor_msgs/CameraInfo ------------------------------------------------------------------

FOCAL = st.one_of(st.floats(1e-3, 1e4), st.floats(1e-3, 1e4),
                  st.sampled_from([0.0, -0.0, -100.0, NAN, INF, -INF, 1e-300, 1e300, 5e-324]))
COORD = st.one_of(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4),
                  st.sampled_from([NAN, INF, -INF, 1e308, -1e308]))
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)


@st.composite
def camera_info_fields(draw):
    """A calibrated CameraInfo (sometimes with binning and ROI), then 0-3 of its fields broken."""
    W, H = draw(st.integers(1, 12)), draw(st.integers(1, 12))
    fx, fy = draw(st.floats(1e-3, 1e4)), draw(st.floats(1e-3, 1e4))
    cx, cy = draw(st.floats(-1e4, 1e4)), draw(st.floats(-1e4, 1e4))
    f = dict(width=W, height=H, roi=(0, 0, 0, 0), binning=(0, 0), d=[0.0] * 5,
             model=draw(st.sampled_from(['plumb_bob', 'rational_polynomial', 'equidistant'])),
             k=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
             p=[fx, 0.0, cx, draw(st.floats(-10, 10)), 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    if draw(st.booleans()):
        x0, y0 = draw(st.integers(0, W - 1)), draw(st.integers(0, H - 1))
        f['roi'] = (x0, y0, draw(st.integers(1, W - x0)), draw(st.integers(1, H - y0)))
        f['binning'] = (draw(st.integers(0, 3)), draw(st.integers(0, 3)))
    for _ in range(draw(st.sampled_from([0, 0, 1, 1, 2, 3]))):
        what = draw(st.sampled_from(['width', 'height', 'binning', 'roi', 'k', 'p', 'k', 'p',
                                     'k_length', 'p_length', 'third_row', 'd', 'd_length',
                                     'model']))
        if what in ('width', 'height'):
            f[what] = draw(st.one_of(st.just(0), st.sampled_from(ADVERSARIAL_INTS)))
        elif what == 'binning':
            f['binning'] = (draw(st.sampled_from(ADVERSARIAL_INTS + [5, 13])), f['binning'][1])
        elif what == 'roi':
            f['roi'] = tuple(draw(sizes(14)) for _ in range(4))
        elif what in ('k', 'p') and f[what]:
            m = list(f[what])
            m[draw(st.integers(0, len(m) - 1))] = draw(st.one_of(
                st.sampled_from([0.0, -0.0, -100.0, NAN, INF, -INF, 1e-300, 1e300, 5e-324, 1e308]),
                ANY_FLOAT))
            f[what] = m
        elif what in ('k_length', 'p_length'):
            key = what[0]
            keep = draw(st.integers(0, max(0, len(f[key]) - 1)))
            f[key] = f[key][:keep] + [1.0] * draw(st.integers(0, 2))
        elif what == 'third_row':
            key = draw(st.sampled_from(['k', 'p']))
            m = list(f[key])
            if len(m) in (9, 12):
                m[-3 if key == 'k' else -4] = draw(st.sampled_from([1e-6, 0.5, 2.0, NAN]))
            f[key] = m
        elif what == 'd':
            f['d'] = f['d'] + [draw(st.sampled_from([NAN, INF, -INF]))]
        elif what == 'd_length':  # any length is valid
            f['d'] = draw(st.lists(st.floats(-1, 1), max_size=14))
        else:
            f['model'] = draw(st.text(max_size=8))
    return f


def ref_reduced(f, which):
    """(matrix with binning and ROI applied, width, height) per image_geometry; None if the
    message is malformed."""
    ints = [f['width'], f['height'], *f['binning'], *f['roi']]
    vals = np.array(f[which], np.float64)
    n = 9 if which == 'k' else 12
    # k and p are fixed-size fields: either of the wrong length makes the message malformed
    if not _in_u32(*ints) or len(f['k']) != 9 or len(f['p']) != 12:
        return None
    M = vals.reshape(3, n // 3).copy()
    W, H = f['width'], f['height']
    bx, by = f['binning'][0] or 1, f['binning'][1] or 1
    x0, y0, rw, rh = f['roi']
    if (x0, y0, rw, rh) == (0, 0, 0, 0):
        rw, rh = W, H
    if W == 0 or H == 0 or rw == 0 or rh == 0 or x0 + rw > W or y0 + rh > H:
        return None
    w, h = rw // bx, rh // by
    if w == 0 or h == 0:
        return None
    M[0, 2] -= x0
    M[1, 2] -= y0
    cols_x = [0, 2] if n == 9 else [0, 2, 3]
    cols_y = [1, 2] if n == 9 else [1, 2, 3]
    M[0, cols_x] /= bx
    M[1, cols_y] /= by
    if not (np.isfinite(M).all() and M[0, 0] > 0 and M[1, 1] > 0
            and np.allclose(M[2, :3], [0, 0, 1], atol=1e-9)):
        return None
    return M, w, h


@FUZZ
@given(st.sampled_from(FAMILIES), camera_info_fields())
def prop_camera_info_to_intrinsics(fam, f):
    outcome, got = attempt(ma.camera_info_to_intrinsics, make_camera_info(fam, f))
    ref = ref_reduced(f, 'k')
    if ref is not None and not np.isfinite(f['d']).all():
        ref = None
    assert (outcome == 'decoded') == (ref is not None), (outcome, got)
    if ref is not None:
        K, w, h, model, D = got
        assert K.shape == (3, 3) and K.dtype == np.float64
        np.testing.assert_allclose(K, ref[0], rtol=1e-12)
        assert (w, h) == ref[1:] and type(w) is int and type(h) is int
        assert model == f['model']
        same(D, np.array(f['d'], np.float64).reshape(-1))
    record('camera_info_to_intrinsics', outcome)


def test_camera_info_to_intrinsics():
    run_property('camera_info_to_intrinsics', prop_camera_info_to_intrinsics, 'decoded',
                 'refused')


@FUZZ
@given(st.sampled_from(FAMILIES), camera_info_fields())
def prop_camera_info_to_projection(fam, f):
    outcome, got = attempt(ma.camera_info_to_projection, make_camera_info(fam, f))
    ref = ref_reduced(f, 'p')
    assert (outcome == 'decoded') == (ref is not None), (outcome, got)
    if ref is not None:
        P = ref[0]
        np.testing.assert_allclose(got, [P[0, 0], P[1, 1], P[0, 2], P[1, 2]], rtol=1e-12)
    record('camera_info_to_projection', outcome)


def test_camera_info_to_projection():
    run_property('camera_info_to_projection', prop_camera_info_to_projection,
                 'decoded', 'refused')


# ---- sensor_msgs/PointCloud2 -----------------------------------------------------------------

REF_DATATYPES = {1: 'i1', 2: 'u1', 3: 'i2', 4: 'u2', 5: 'i4', 6: 'u4', 7: 'f4', 8: 'f8'}


@st.composite
def cloud_fields(draw):
    """A well-formed cloud of random fields, then 0-3 of its fields broken."""
    fields, end = [], 0
    for name in draw(st.lists(st.sampled_from(['x', 'y', 'z', 'rgb', 'intensity', 'ring']),
                              max_size=4, unique=True)):
        datatype = draw(st.integers(1, 8))
        count = draw(st.sampled_from([1, 1, 1, 0, 2, 3]))
        size = np.dtype(REF_DATATYPES[datatype]).itemsize
        offset = draw(st.sampled_from([end, end, -(-end // size) * size, end + 3]))
        fields.append(dict(name=name, datatype=datatype, offset=offset, count=count))
        end = max(end, offset + size * max(count, 1))
    ps = end + draw(st.sampled_from([0, 0, 1, 4, 8]))
    h, w = draw(st.integers(0, 4)), draw(st.integers(0, 6))
    rs = w * ps + draw(st.sampled_from([0, 0, 0, 3]))
    f = dict(fields=fields, point_step=ps, row_step=rs, height=h, width=w,
             is_bigendian=draw(st.booleans()))
    n = rs * h
    for _ in range(draw(st.sampled_from([0, 0, 1, 1, 2, 3]))):
        what = draw(st.sampled_from(['height', 'width', 'point_step', 'row_step', 'data', 'data',
                                     'datatype', 'offset', 'count', 'name', 'duplicate']))
        pf = draw(st.sampled_from(f['fields'])) if f['fields'] else None
        if what in ('height', 'width', 'point_step', 'row_step'):
            f[what] = draw(st.one_of(st.integers(0, 64), st.sampled_from(ADVERSARIAL_INTS)))
        elif what == 'data':
            n = max(0, n + draw(st.sampled_from([-8, -1, 1, 7])))
        elif pf is None:
            continue
        elif what == 'datatype':
            pf['datatype'] = draw(st.sampled_from([0, 9, 255, -1, 256]))
        elif what in ('offset', 'count'):
            pf[what] = draw(st.one_of(st.integers(0, 64), st.sampled_from(ADVERSARIAL_INTS)))
        elif what == 'name':
            pf['name'] = draw(st.sampled_from(['', 'x', 'y']))
        else:
            f['fields'].append(dict(pf))
    f['data'] = _fill(draw(st.integers(0, U32 - 1)), n,
                      draw(st.sampled_from([None, 'f4', 'f8'])), f['is_bigendian'], 'special')
    return f


def ref_cloud(f):
    """dict name -> values (shape (W,) for height 1 else (H,W), plus (count,) for count > 1),
    decoded point by point; None if the cloud is malformed."""
    h, w, ps, rs, data = f['height'], f['width'], f['point_step'], f['row_step'], f['data']
    if not _in_u32(h, w, ps, rs) or (w > 0 and ps == 0) or rs < w * ps or len(data) != rs * h:
        return None
    if ps >= 1 << 31:  # more than numpy can hold in one item
        return None
    layout, seen = [], set()
    for pf in f['fields']:
        if not (_in_u32(pf['offset'], pf['count']) and pf['datatype'] in REF_DATATYPES):
            return None
        if not pf['name'] or pf['name'] in seen:
            return None
        seen.add(pf['name'])
        count = pf['count'] or 1
        dt = np.dtype(REF_DATATYPES[pf['datatype']]).newbyteorder('>' if f['is_bigendian'] else '<')
        if pf['offset'] + dt.itemsize * count > ps:
            return None
        layout.append((pf['name'], dt, pf['offset'], count))
    lead = (w,) if h == 1 else (h, w)
    out = {}
    for name, dt, off, count in layout:
        shape = lead + ((count,) if count > 1 else ())
        if h * w == 0:
            out[name] = np.zeros(shape, dt.newbyteorder('='))
            continue
        vals = [np.frombuffer(data, dt, count=count, offset=r * rs + c * ps + off)
                for r in range(h) for c in range(w)]
        out[name] = np.stack(vals).reshape(shape).astype(dt.newbyteorder('='))
    return out


@FUZZ
@given(st.sampled_from(FAMILIES), cloud_fields())
def prop_pointcloud2_to_numpy(fam, f):
    outcome, got = attempt(ma.pointcloud2_to_numpy, make_cloud(fam, f), nbytes=len(f['data']))
    ref = ref_cloud(f)
    assert (outcome == 'decoded') == (ref is not None), (outcome, got)
    if ref is not None:
        assert got.shape == ((f['width'],) if f['height'] == 1 else (f['height'], f['width']))
        assert list(got.dtype.names or ()) == list(ref)
        for name, values in ref.items():
            same(np.asarray(got[name]), values)
            assert got[name].dtype.isnative
    record('pointcloud2_to_numpy', outcome)


def test_pointcloud2_to_numpy():
    run_property('pointcloud2_to_numpy', prop_pointcloud2_to_numpy,
                 'decoded', 'refused')


# ---- tokens (PointCloud2 as a stamped tensor) ------------------------------------------------

@st.composite
def token_fields(draw):
    V, T, C = draw(st.integers(0, 3)), draw(st.integers(0, 4)), draw(st.integers(1, 5))
    big = draw(st.booleans())
    with np.errstate(over='ignore'):  # 1e308 -> inf in float32, on purpose
        specials = np.array(SPECIAL_FLOATS).astype(np.float32)
    values = np.random.default_rng(draw(st.integers(0, U32 - 1))).choice(specials, size=(V, T, C))
    f = dict(fields=[dict(name='token', datatype=7, offset=0, count=C)], height=V, width=T,
             point_step=4 * C, row_step=4 * C * T, is_bigendian=big,
             data=values.astype('>f4' if big else '<f4').tobytes())
    broken = draw(st.sampled_from(['none', 'none', 'none', 'name', 'datatype', 'offset',
                                   'count', 'extra_field', 'no_field', 'point_step',
                                   'row_step', 'height', 'width', 'data']))
    tf = f['fields'][0]
    if broken == 'name':
        tf['name'] = draw(st.sampled_from(['', 'x', 'Token', 'token ']))
    elif broken in ('datatype', 'offset', 'count'):
        tf[broken] = draw(st.one_of(st.integers(0, 9), st.sampled_from(ADVERSARIAL_INTS)))
    elif broken == 'extra_field':
        f['fields'].append(dict(name='x', datatype=7, offset=0, count=1))
    elif broken == 'no_field':
        f['fields'] = []
    elif broken in ('point_step', 'row_step', 'height', 'width'):
        f[broken] = draw(st.one_of(st.integers(0, 40), st.sampled_from(ADVERSARIAL_INTS)))
    elif broken == 'data':
        n = len(f['data'])
        f['data'] = f['data'][:draw(st.integers(0, max(0, n - 1)))] if n and draw(
            st.booleans()) else f['data'] + bytes(draw(st.integers(1, 8)))
    f['values'] = values if broken == 'none' else None  # what the sender meant
    return f


def ref_tokens(f):
    if len(f['fields']) != 1:
        return None
    tf = f['fields'][0]
    if (tf['name'], tf['datatype'], tf['offset']) != ('token', 7, 0):
        return None
    C, V, T = tf['count'], f['height'], f['width']
    if not (_in_u32(C, V, T, f['point_step'], f['row_step']) and C >= 1):
        return None
    if f['point_step'] != 4 * C or f['row_step'] != 4 * C * T or len(f['data']) != 4 * C * T * V:
        return None
    return np.frombuffer(f['data'], '>f4' if f['is_bigendian'] else '<f4').reshape(
        V, T, C).astype(np.float32)


@FUZZ
@given(st.sampled_from(FAMILIES), token_fields())
def prop_tokens_from_msg(fam, f):
    fields = {k: v for k, v in f.items() if k != 'values'}
    outcome, got = attempt(ma.tokens_from_msg, make_cloud(fam, fields), nbytes=len(f['data']))
    ref = ref_tokens(f)
    assert (outcome == 'decoded') == (ref is not None), (outcome, got)
    if ref is not None:
        same(np.asarray(got), ref)
        if f['values'] is not None:
            same(np.asarray(got), f['values'])
    record('tokens_from_msg', outcome)


def test_tokens_from_msg():
    run_property('tokens_from_msg', prop_tokens_from_msg, 'decoded', 'refused')


# ---- geometry_msgs poses ---------------------------------------------------------------------

POSE_FLOAT = st.one_of(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1e3, 1e3),
                       st.sampled_from([0.0, -0.0, 1e-13, 1e-200, 5e-324, 1e200, -1e200, 1e308,
                                        -1.7e308, NAN, INF, -INF]))


def ref_rotation(q):
    """Rotation matrix of quaternion q (x, y, z, w), by rotating the basis vectors with the
    Hamilton product q v q*; None for a non-finite or (near-)zero quaternion."""
    if not all(math.isfinite(v) for v in q):
        return None
    m = max(abs(v) for v in q)
    if m == 0:
        return None
    q = [v / m for v in q]  # first: |q| of (1e308, 1.7e308, ...) is beyond float range
    n = math.hypot(*q)
    if not n > 1e-12 / m:
        return None
    x, y, z, w = (v / n for v in q)

    def mul(a, b):
        return (a[3] * b[0] + a[0] * b[3] + a[1] * b[2] - a[2] * b[1],
                a[3] * b[1] - a[0] * b[2] + a[1] * b[3] + a[2] * b[0],
                a[3] * b[2] + a[0] * b[1] - a[1] * b[0] + a[2] * b[3],
                a[3] * b[3] - a[0] * b[0] - a[1] * b[1] - a[2] * b[2])

    qq, qc = (x, y, z, w), (-x, -y, -z, w)
    cols = [mul(mul(qq, e + (0.0,)), qc)[:3] for e in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0),
                                                       (0.0, 0.0, 1.0))]
    return np.array(cols).T


@FUZZ
@given(st.sampled_from(FAMILIES), st.sampled_from(POSE_KINDS),
       st.tuples(POSE_FLOAT, POSE_FLOAT, POSE_FLOAT), st.tuples(POSE_FLOAT, POSE_FLOAT, POSE_FLOAT, POSE_FLOAT))
def prop_pose_to_matrix(fam, kind, t, q):
    outcome, got = attempt(ma.pose_to_matrix, make_pose(fam, kind, t, q))
    R = ref_rotation(q)
    ok = R is not None and all(math.isfinite(v) for v in t)
    assert (outcome == 'decoded') == ok, (outcome, got, t, q)
    if ok:
        assert got.shape == (4, 4) and got.dtype == np.float64
        assert got[3].tolist() == [0.0, 0.0, 0.0, 1.0]
        assert got[:3, 3].tolist() == list(t)
        np.testing.assert_allclose(got[:3, :3], R, atol=1e-12)
        np.testing.assert_allclose(got[:3, :3].T @ got[:3, :3], np.eye(3), atol=1e-12)
    record('pose_to_matrix', outcome)


def test_pose_to_matrix():
    run_property('pose_to_matrix', prop_pose_to_matrix, 'decoded', 'refused')


# ---- stamps ----------------------------------------------------------------------------------

@FUZZ
@given(st.sampled_from(FAMILIES), st.integers(-2**31, 2**31 - 1),
       st.one_of(st.integers(0, 999_999_999), st.sampled_from([10**9, U32 - 1, -1])))
def prop_stamp_to_ns(fam, sec, nanosec):
    Time = ma.msg_class(None if fam == 'rclpy' else TS, 'builtin_interfaces/msg/Time')
    stamp = Time(sec=sec, nanosec=nanosec, check_fields=False) if fam == 'rclpy' else \
        Time(sec=sec, nanosec=nanosec)
    if fam == 'cdr' and 0 <= nanosec < U32:
        stamp = TS.deserialize_cdr(TS.serialize_cdr(stamp, stamp.__msgtype__), stamp.__msgtype__)
    outcome, got = attempt(ma.stamp_to_ns, stamp)
    ok = 0 <= nanosec < 10**9
    assert (outcome == 'decoded') == ok, (outcome, got)
    if ok:
        assert got == sec * 10**9 + nanosec
        back = ma.ns_to_stamp(got, None if fam == 'rclpy' else TS)
        assert (back.sec, back.nanosec) == (sec, nanosec)
    record('stamp_to_ns', outcome)


def test_stamp_to_ns():
    run_property('stamp_to_ns', prop_stamp_to_ns, 'decoded', 'refused')


# ---- depth image + camera info (+ colour) -> cloud, as depth_image_proc ----------------------

@st.composite
def depth_cloud_case(draw):
    h, w = draw(st.integers(1, 5)), draw(st.integers(1, 5))
    enc = draw(st.sampled_from(['16UC1', '32FC1', '16UC1', '32FC1', 'mono16', '8UC1']))
    dtype, _ = REF_ENCODINGS[enc]
    big = draw(st.sampled_from([0, 0, 1]))
    item = np.dtype(dtype).itemsize
    step = w * item + draw(st.sampled_from([0, 0, 0, 3]))
    n = step * h - draw(st.sampled_from([0] * 8 + [1]))  # sometimes truncated
    depth = dict(height=h, width=w, step=step, encoding=enc, is_bigendian=big,
                 data=_fill(draw(st.integers(0, U32 - 1)), n, dtype, bool(big),
                            draw(st.sampled_from(['random', 'special']))))
    fx, fy = draw(st.floats(1.0, 1e3)), draw(st.floats(1.0, 1e3))
    cx, cy = draw(st.floats(-10, 10)), draw(st.floats(-10, 10))
    iw = w + draw(st.sampled_from([0] * 6 + [1, -1]))
    info = dict(width=iw, height=h, roi=(0, 0, 0, 0), binning=(0, 0), d=[0.0] * 5,
                model='plumb_bob', k=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
                p=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    if draw(st.integers(0, 9)) == 0:
        info['p'][0] = draw(st.sampled_from([0.0, -1.0, NAN]))
    rgb = None
    if draw(st.booleans()):
        renc = draw(st.sampled_from(['rgb8', 'bgr8', 'rgba8', 'bgra8', 'mono8', 'rgb16',
                                     'mono16', '8UC3', '32FC1']))
        rdt, rch = REF_ENCODINGS[renc]
        rw = w + draw(st.sampled_from([0] * 6 + [1]))
        rstep = rw * rch * np.dtype(rdt).itemsize
        rgb = dict(height=h, width=rw, step=rstep, encoding=renc, is_bigendian=0,
                   data=_fill(draw(st.integers(0, U32 - 1)), rstep * h, None, False, 'random'))
    return depth, info, rgb


def ref_depth_cloud(depth, info, rgb):
    """x y z (H,W,3) float32 and rgb uint32 (H,W) or None, as depth_image_proc's
    point_cloud_xyz(rgb); None if an input is malformed or they do not fit together."""
    px = ref_image(depth)
    P = ref_reduced(info, 'p')
    if px is None or depth['encoding'] not in ('16UC1', '32FC1') or P is None:
        return None
    P, iw, ih = P
    h, w = px.shape
    if (iw, ih) != (w, h):
        return None
    colours = None
    if rgb is not None:
        if (rgb['width'], rgb['height']) != (w, h) or ref_rgb(rgb) is None:
            return None
        c = ref_rgb(rgb).astype(np.uint32)
        colours = (c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]
    cx, cy = np.float32(P[0, 2]), np.float32(P[1, 2])
    if depth['encoding'] == '16UC1':
        d, unit, valid = px.astype(np.float32), np.float32(0.001), px != 0
    else:
        d, unit, valid = px, np.float32(1.0), np.isfinite(px)
    u = np.arange(w, dtype=np.float32)[None, :]
    v = np.arange(h, dtype=np.float32)[:, None]
    with np.errstate(invalid='ignore', over='ignore'):
        xyz = np.stack(np.broadcast_arrays((u - cx) * d * np.float32(float(unit) / P[0, 0]),
                                           (v - cy) * d * np.float32(float(unit) / P[1, 1]),
                                           d * unit), -1).astype(np.float32)
    xyz[~valid] = np.nan
    return xyz, colours


@FUZZ
@given(st.sampled_from(FAMILIES), depth_cloud_case())
def prop_depth_to_pointcloud2(fam, case):
    depth, info, rgb = case
    msgs = (make_image(fam, depth), make_camera_info(fam, info),
            None if rgb is None else make_image(fam, rgb))
    nbytes = len(depth['data']) + (0 if rgb is None else len(rgb['data']))
    outcome, got = attempt(ma.depth_to_pointcloud2, *msgs, nbytes=nbytes)
    ref = ref_depth_cloud(depth, info, rgb)
    assert (outcome == 'decoded') == (ref is not None), (outcome, got)
    if ref is not None:
        xyz, colours = ref
        cloud = ma.pointcloud2_to_numpy(got)
        cloud = cloud.reshape(xyz.shape[:2])
        assert (got.height, got.width) == xyz.shape[:2] and not got.is_dense
        got_xyz = np.stack([cloud['x'], cloud['y'], cloud['z']], -1)
        assert np.array_equal(np.isnan(got_xyz), np.isnan(xyz))
        np.testing.assert_allclose(got_xyz, xyz, rtol=2e-6, atol=0)
        if colours is None:
            assert 'rgb' not in cloud.dtype.names
        else:
            assert np.array_equal(cloud['rgb'].view('<u4'), colours)
    record('depth_to_pointcloud2', outcome)


def test_depth_to_pointcloud2():
    run_property('depth_to_pointcloud2', prop_depth_to_pointcloud2,
                 'decoded', 'refused')


# ---- builders -> readers: random arrays come back exactly, also from big-endian senders ------

@ROUNDTRIP
@given(st.sampled_from(FAMILIES), st.sampled_from(sorted(REF_ENCODINGS)), st.integers(0, 5),
       st.integers(0, 5), st.integers(0, U32 - 1), st.booleans())
def prop_image_roundtrip(fam, enc, h, w, seed, big_sender):
    dtype, ch = REF_ENCODINGS[enc]
    shape = (h, w) if ch == 1 else (h, w, ch)
    n = int(np.prod(shape)) * np.dtype(dtype).itemsize
    arr = np.frombuffer(_fill(seed, n, dtype, False, 'special'), np.dtype(dtype).newbyteorder('<'))
    arr = arr.astype(dtype).reshape(shape)
    cls = None if fam == 'rclpy' else TS
    msg = ma.numpy_to_image(arr, enc, cls=cls)
    if big_sender and np.dtype(dtype).itemsize > 1:
        # What a big-endian camera sends: every item byte-swapped and is_bigendian set.
        swapped = arr.astype(np.dtype(dtype).newbyteorder('>')).tobytes()
        msg.data = array.array('B', swapped) if fam == 'rclpy' else np.frombuffer(swapped, np.uint8)
        msg.is_bigendian = 1
    if fam == 'cdr':
        msg = _via_cdr(msg)
    same(np.asarray(ma.image_to_numpy(msg)), arr)
    record('image_roundtrip', 'decoded')


def test_image_roundtrip():
    run_property('image_roundtrip', prop_image_roundtrip, 'decoded')


@ROUNDTRIP
@given(st.sampled_from(FAMILIES), st.integers(0, 4), st.integers(1, 5), st.booleans(),
       st.booleans(), st.integers(0, U32 - 1))
def prop_cloud_roundtrip(fam, h, w, organized, with_colour, seed):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(h, w, 3)).astype(np.float32)
    pts[rng.random((h, w, 3)) < 0.2] = np.nan
    pts[rng.random((h, w, 3)) < 0.05] = np.inf
    colours = rng.integers(0, 256, (h, w, 3), dtype=np.uint8) if with_colour else None
    conf = rng.random((h, w)).astype(np.float32)
    cls = None if fam == 'rclpy' else TS.types['sensor_msgs/msg/PointCloud2']
    flat = (lambda a: a) if organized else (lambda a: a.reshape((h * w,) + a.shape[2:]))
    msg = ma.points_to_pointcloud2(flat(pts), None if colours is None else flat(colours), cls=cls,
                                   organized=organized, extra_fields={'confidence': flat(conf)})
    if fam == 'cdr':
        msg = _via_cdr(msg)
    cloud = ma.pointcloud2_to_numpy(msg)
    xyz = pts.reshape(-1, 3)
    keep = np.ones(len(xyz), bool) if organized else np.isfinite(xyz).all(1)
    got = np.stack([cloud['x'], cloud['y'], cloud['z']], -1).reshape(-1, 3)
    same(got, xyz[keep])
    same(cloud['confidence'].reshape(-1), conf.reshape(-1)[keep])
    if colours is not None:
        c = colours.reshape(-1, 3)[keep].astype(np.uint32)
        assert np.array_equal(cloud['rgb'].reshape(-1).view('<u4'),
                              (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2])
    record('cloud_roundtrip', 'decoded')


def test_cloud_roundtrip():
    run_property('cloud_roundtrip', prop_cloud_roundtrip, 'decoded')


@ROUNDTRIP
@given(st.sampled_from(FAMILIES), st.sampled_from(POSE_KINDS[:4]),
       st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: math.hypot(*q) > 1e-3),
       st.tuples(*[st.floats(-1e4, 1e4)] * 3))
def prop_pose_roundtrip(fam, kind, q, t):
    T = np.eye(4)
    T[:3, :3] = ref_rotation(q)
    T[:3, 3] = t
    msg = ma.matrix_to_pose(T, cls=ma.msg_class(None if fam == 'rclpy' else TS, kind))
    if fam == 'cdr':
        msg = _via_cdr(msg)
    np.testing.assert_allclose(ma.pose_to_matrix(msg), T, atol=1e-12)
    record('pose_roundtrip', 'decoded')


def test_pose_roundtrip():
    run_property('pose_roundtrip', prop_pose_roundtrip, 'decoded')


# ---- regressions: each raised another exception type, or gave a wrong answer, before ---------

def _rosbags_image(**kw):
    fields = dict(height=1, width=1, encoding='mono8', is_bigendian=0, step=1,
                  data=np.zeros(1, np.uint8))
    fields.update(kw)
    return TS.types['sensor_msgs/msg/Image'](header=_header('rosbags'), **fields)


def _cloud(**kw):
    msg = ma.points_to_pointcloud2(np.zeros((2, 3), np.float32), cls=TS)
    for k, v in kw.items():
        setattr(msg, k, v)
    return msg


@pytest.mark.parametrize('read, msg, message', [
    (ma.image_to_numpy, _rosbags_image(data=[300]), 'Image.data is not a uint8 sequence'),
    (ma.image_to_numpy, _rosbags_image(encoding=5), 'Image.encoding is 5, expected a string'),
    (ma.image_to_numpy, _rosbags_image(encoding='8UC1\n'), "Image.encoding is '8UC1\\n'"),
    (ma.image_to_numpy, _rclpy('sensor_msgs/msg/Image', height=-1, width=-1, step=0,
                               encoding='rgb8'), 'Image.height is -1, expected 0 .. 2**32 - 1'),
    (ma.image_to_rgb, _rosbags_image(height=0, width=2**70, step=2**70,
                                     data=np.zeros(0, np.uint8)),
     'Image.width is 1180591620717411303424'),
    (ma.pointcloud2_to_numpy, _cloud(point_step=2**31, row_step=2**32 - 1, height=0, width=1),
     'PointCloud2.point_step is 2147483648'),
    (ma.pointcloud2_to_numpy, _cloud(fields=[TS.types['sensor_msgs/msg/PointField'](
        name='x', offset=0, datatype=7, count=-3)]), "PointCloud2.fields['x'].count is -3"),
])
def test_regressions_raise_message_format_error(read, msg, message):
    with pytest.raises(ma.MessageFormatError) as e:
        read(msg)
    assert message in str(e.value), str(e.value)


def test_regression_negative_binning_is_refused_not_a_negative_width():
    info = ma.intrinsics_to_camera_info(np.array([[100, 0, 50], [0, 100, 40], [0, 0, 1.]]), 100, 80,
                                        cls=TS)
    info.binning_x = -3
    with pytest.raises(ma.MessageFormatError, match='CameraInfo.binning_x is -3'):
        ma.camera_info_to_intrinsics(info)


def test_regression_huge_quaternion_is_normalised_not_identity():
    msg = make_pose('rclpy', 'geometry_msgs/msg/Pose', (0.0, 0.0, 0.0), (1e200, 1e200, 0.0, 0.0))
    R = ma.pose_to_matrix(msg)[:3, :3]
    np.testing.assert_allclose(R, ref_rotation((1.0, 1.0, 0.0, 0.0)), atol=1e-12)
    assert not np.allclose(R, np.eye(3))
