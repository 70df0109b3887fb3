#!/usr/bin/env python3
"""Record the sample bags in bags/ from the synthetic generator, bit for bit from a seed.

    .venv/bin/python bags/record_samples.py              # (re)write every sample bag
    .venv/bin/python bags/record_samples.py tabletop_rgbd_2cam
    .venv/bin/python bags/record_samples.py --check      # re-record into a temp dir and
                                                         # compare every file's sha256

Each bag is a rosbag2 directory (metadata.yaml + one .mcap with zstd chunk compression) plus
a params file `bags/<name>.yaml` for magp_node / magp_replay with the static cameras'
extrinsics. The scene is fixed; cameras move on smooth paths, like a robot's. Stamps jitter by
a few ms between cameras and receive times lag stamps, like real drivers. Ground truth rides
along: `<camera>/gt/depth` (32FC1, true z-depth) and `gt/poses` (PoseArray, world frame, one
pose per camera at its own image stamp, in the order of metadata custom_data `gt_cameras`).

Bit for bit holds with the pinned requirements.txt (numpy, opencv, mcap, zstandard, rosbags):
everything is drawn from seeded generators and written with fixed chunking, compression and
stamps; nothing reads the clock.
"""

import argparse
import hashlib
import pathlib
import shutil
import sys
import tempfile

import numpy as np
import yaml

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from magp_ros.training import synth  # noqa: E402
from magp_ros.training.synth.scenes import inside_any  # noqa: E402

W, H = 320, 240
T0_NS = 1_700_000_000_000_000_000  # fixed epoch: bags must not depend on the clock
NS = 1_000_000_000
# Messages are grouped by topic within 1 s windows and chunked (uncompressed size), so
# consecutive frames of a static camera share one zstd stream and cost next to nothing after
# the first; a reader holds about one chunk decompressed. The tabletop bag's 1 s window is
# ~30 MB: 16 MiB chunks restart the stream twice a window, not eight times (18.4 against
# 20.0 MB). The room bag's is ~5 MB: 4 MiB chunks keep it about a chunk a window, so a cut
# file keeps its first windows readable.
CHUNK_SIZE = 4 * 1024 * 1024
TABLETOP_CHUNK_SIZE = 16 * 1024 * 1024
GROUP_WINDOW_S = 1.0
LIBRARY = 'magp_ros bags/record_samples.py'
# zstd level for chunks and sqlite3 messages: 19 instead of the writers' default 3 is 25 %
# smaller on these bags; readers need no setting (the level is not part of the format)
ZSTD_LEVEL = 19
# The static head camera's depth noise and holes cycle through this many sensor draws: its
# frames repeat within a 1 s chunk and cost next to nothing after the first (fresh draws
# every frame cost 62 kB a frame, more than the moving wrist camera's colour image)
HEAD_DEPTH_DRAWS = 4


class _Zstd:
    """Stands in for the writers' zstd module: compress at ZSTD_LEVEL."""

    def __init__(self, module):
        self._module = module

    def compress(self, data):
        import zstandard
        return zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress(data)

    def __getattr__(self, name):
        return getattr(self._module, name)


def _typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


# -- writing ----------------------------------------------------------------------------------

class McapBag:
    """A rosbag2 directory with one chunk-compressed mcap file, written in stamp order."""

    def __init__(self, path, typestore, custom_data=None, chunk_size=CHUNK_SIZE):
        from mcap.writer import CompressionType, Writer
        self.path = pathlib.Path(path)
        self.path.mkdir(parents=True)
        self.ts = typestore
        self.file = self.path / f'{self.path.name}.mcap'
        self._f = open(self.file, 'xb')
        import mcap.writer
        if not isinstance(mcap.writer.zstandard, _Zstd):
            mcap.writer.zstandard = _Zstd(mcap.writer.zstandard)
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile='ros2', library=LIBRARY)
        self._schemas = {}
        self._channels = {}  # topic -> (channel id, msgtype)
        self._counts = {}
        self._seq = {}
        self._pending = []   # (log_ns, order, topic, msgtype, msg)
        self._order = 0
        self.custom_data = dict(custom_data or {})

    def add(self, log_ns, topic, msg):
        """Queue a message; they are written sorted by receive time on close."""
        self._pending.append((int(log_ns), self._order, topic, msg.__msgtype__, msg))
        self._order += 1

    def _channel(self, topic, msgtype):
        if topic not in self._channels:
            if msgtype not in self._schemas:
                msgdef, _ = self.ts.generate_msgdef(msgtype, ros_version=2)
                self._schemas[msgtype] = self._w.register_schema(
                    name=msgtype, encoding='ros2msg', data=msgdef.encode())
            cid = self._w.register_channel(
                topic=topic, message_encoding='cdr', schema_id=self._schemas[msgtype],
                metadata={'offered_qos_profiles': ''})
            self._channels[topic] = (cid, msgtype)
            self._counts[topic] = 0
            self._seq[topic] = 0
        return self._channels[topic][0]

    def close(self):
        # Within each window, messages go topic by topic (each topic in stamp order), so a
        # static camera's identical frames sit next to each other in one zstd stream. MCAP
        # readers order by the message index; chunks overlap in time by at most a window.
        self._pending.sort(key=lambda x: (x[0], x[1]))
        first = {}
        for item in self._pending:
            first.setdefault(item[2], len(first))
        start = self._pending[0][0]
        end = self._pending[-1][0]
        window = int(GROUP_WINDOW_S * NS)
        ordered = sorted(self._pending, key=lambda x: ((x[0] - start) // window, first[x[2]],
                                                       x[0], x[1]))
        self._pending = []
        for log_ns, _, topic, msgtype, msg in ordered:
            cid = self._channel(topic, msgtype)
            data = bytes(self.ts.serialize_cdr(msg, msgtype))
            self._w.add_message(channel_id=cid, log_time=log_ns, publish_time=log_ns,
                                sequence=self._seq[topic], data=data)
            self._seq[topic] += 1
            self._counts[topic] += 1
        self._w.finish()
        self._f.close()
        write_metadata(self.path, 'mcap', [self.file.name], start, end - start,
                       [(t, self._channels[t][1], self._counts[t]) for t in self._channels],
                       self.ts, self.custom_data)


def write_metadata(path, storage, files, start, duration, topics, ts, custom_data,
                   compression_mode='', compression_format=''):
    """rosbag2 metadata.yaml, version 8 (what Jazzy's rosbag2 writes)."""
    count = sum(c for _, _, c in topics)
    info = {
        'version': 8,
        'storage_identifier': storage,
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': t, 'type': mt, 'serialization_format': 'cdr',
                                'offered_qos_profiles': '',
                                'type_description_hash': ts.hash_rihs01(mt)},
             'message_count': c} for t, mt, c in topics],
        'compression_format': compression_format,
        'compression_mode': compression_mode,
        'relative_file_paths': list(files),
        'files': [{'path': f, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': count}
                  for f in files],
        'custom_data': dict(custom_data) or None,
        'ros_distro': 'jazzy',
    }
    text = yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False)
    (pathlib.Path(path) / 'metadata.yaml').write_text(text)


def copy_to_sqlite3(src, dst):
    """The same messages in sqlite3 storage, zstd-compressed per message."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.rosbag2 import writer as rosbags_writer
    if not isinstance(rosbags_writer.zstd, _Zstd):
        rosbags_writer.zstd = _Zstd(rosbags_writer.zstd)
    src, dst = pathlib.Path(src), pathlib.Path(dst)
    ts = _typestore()
    with AnyReader([src]) as reader:
        custom = yaml.safe_load((src / 'metadata.yaml').read_text())[
            'rosbag2_bagfile_information'].get('custom_data') or {}
        writer = Writer(dst, version=8, storage_plugin=StoragePlugin.SQLITE3)
        writer.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
        for k, v in custom.items():
            writer.set_custom_data(k, v)
        with writer:
            conns = {}
            for c in reader.connections:
                conns[c.id] = writer.add_connection(c.topic, c.msgtype, typestore=ts)
            for c, stamp, raw in reader.messages():
                writer.write(conns[c.id], stamp, raw)
    # rosbags stamps its own name as the distro; say what the data is for.
    meta = dst / 'metadata.yaml'
    text = meta.read_text().replace('ros_distro: rosbags', 'ros_distro: jazzy')
    meta.write_text(text)


# -- messages ---------------------------------------------------------------------------------

class Msgs:
    def __init__(self, ts):
        self.t = ts.types

    def header(self, stamp_ns, frame):
        T = self.t
        return T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=int(stamp_ns // NS),
                                                   nanosec=int(stamp_ns % NS)),
            frame_id=frame)

    def image(self, stamp_ns, frame, array, encoding):
        a = np.ascontiguousarray(array)
        h, w = a.shape[:2]
        step = a.strides[0]
        return self.t['sensor_msgs/msg/Image'](
            header=self.header(stamp_ns, frame), height=h, width=w, encoding=encoding,
            is_bigendian=0, step=step, data=a.view(np.uint8).reshape(-1).copy())

    def camera_info(self, stamp_ns, frame, K, w, h):
        P = np.zeros((3, 4))
        P[:, :3] = K
        return self.t['sensor_msgs/msg/CameraInfo'](
            header=self.header(stamp_ns, frame), height=h, width=w,
            distortion_model='plumb_bob', d=np.zeros(5), k=np.asarray(K, float).reshape(-1),
            r=np.eye(3).reshape(-1), p=P.reshape(-1), binning_x=0, binning_y=0,
            roi=self.t['sensor_msgs/msg/RegionOfInterest'](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))

    def pose(self, T):
        # rounded like a params file's poses: the last bit of a float64 from numpy's vector
        # kernels differs between CPUs (AVX2 against AVX-512), and --check compares bytes
        t = self.t
        x, y, z, qx, qy, qz, qw = pose7(T)
        return t['geometry_msgs/msg/Pose'](
            position=t['geometry_msgs/msg/Point'](x=x, y=y, z=z),
            orientation=t['geometry_msgs/msg/Quaternion'](x=qx, y=qy, z=qz, w=qw))

    def pose_stamped(self, stamp_ns, frame, T):
        return self.t['geometry_msgs/msg/PoseStamped'](header=self.header(stamp_ns, frame),
                                                       pose=self.pose(T))

    def pose_array(self, stamp_ns, frame, Ts):
        return self.t['geometry_msgs/msg/PoseArray'](header=self.header(stamp_ns, frame),
                                                     poses=[self.pose(T) for T in Ts])


def matrix_to_quat(R):
    """Rotation matrix -> (x, y, z, w), w >= 0."""
    m = np.asarray(R, float)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i] = s / 4
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
    q = np.array(q)
    q /= np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    return [float(v) for v in q]


def pose7(T):
    """4x4 -> [x, y, z, qx, qy, qz, qw] for a params file."""
    return [round(float(v), 9) for v in T[:3, 3]] + [round(v, 9) for v in matrix_to_quat(
        T[:3, :3])]


# -- cameras ----------------------------------------------------------------------------------

def _eye_ok(scene, eye, margin):
    return (np.all(eye > scene.room_lo + margin) and np.all(eye < scene.room_hi - margin)
            and not inside_any(scene, eye, margin=margin))


def _orbit(centre, dist, el_deg, az_deg):
    el, az = np.radians(el_deg), np.radians(az_deg)
    return centre + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                     np.sin(el)])


def jittered_stamps(rng, n, rate, offset_ns, jitter_ms):
    """Nominal frame times plus driver jitter (ns), strictly increasing."""
    t = T0_NS + offset_ns + np.round(np.arange(n) * NS / rate).astype(np.int64)
    j = np.clip(rng.normal(0.0, jitter_ms, n), -3 * jitter_ms, 3 * jitter_ms)
    return t + np.round(j * 1e6).astype(np.int64)


def quantise_mm(depth):
    """Sensor depth as the driver reports it: integer millimetres (0 = invalid)."""
    ok = np.isfinite(depth) & (depth > 0) & (depth < 65.535)
    return np.where(ok, np.round(depth * 1000.0), 0).astype(np.uint16)


def mm_to_32fc1(mm):
    """A 32FC1 driver converting its millimetre stream: metres, NaN invalid."""
    return np.where(mm > 0, mm.astype(np.float32) / np.float32(1000.0),
                    np.float32(np.nan)).astype(np.float32)


def gt_depth(depth, quantum):
    """True z-depth rounded to `quantum` metres (2^-13 m = 0.12 mm at tabletop, 2^-10 m =
    0.98 mm at room scale): far below any error we report, and a power of two leaves the
    float32 values' low mantissa bits zero, which makes the 32FC1 images compress."""
    q = 1.0 / quantum
    return (np.round(depth.astype(np.float64) * q) / q).astype(np.float32)


def _render(scene, K, T):
    return synth.render(scene, K, T, W, H)


# -- tabletop_rgbd_2cam -----------------------------------------------------------------------

TABLETOP = dict(seed=10, rate=15.0, duration=10.0)


def _tabletop_rig(seed, duration):
    """Scene, static head pose, wrist path (function of time in s) and intrinsics."""
    for s in range(seed, seed + 50):
        rng = np.random.default_rng(s)
        scene = synth.sample_scene(rng, 'tabletop')
        K_head = synth.intrinsics(rng, W, H, (55.0, 62.0))
        K_wrist = synth.intrinsics(rng, W, H, (68.0, 78.0))
        focus = scene.focus
        objs = [o for o in scene.objects if np.linalg.norm(o['centre'][:2] - focus[:2])
                < 0.8 * scene.focus_radius]
        if len(objs) < 2:
            continue
        # Head: above the table edge, looking down at it, like a mobile manipulator's head.
        head = None
        for dist in np.linspace(1.1, 0.7, 9):
            eye = _orbit(focus, dist, 48.0, -90.0)
            if _eye_ok(scene, eye, 0.05):
                head = synth.look_at(eye, focus + np.array([0.0, 0.05, 0.0]))
                break
        if head is None:
            continue
        target0 = np.mean([o['centre'] for o in objs], axis=0)

        def wrist(t, target0=target0):
            ph = 2 * np.pi * t / duration
            eye = _orbit(target0, 0.42 + 0.06 * np.sin(2 * ph), 58.0 + 12.0 * np.sin(1.3 * ph),
                         -120.0 + 70.0 * np.sin(ph))
            target = target0 + 0.04 * np.array([np.sin(ph), np.cos(ph), 0.0])
            return synth.look_at(eye, target, roll=0.15 * np.sin(1.7 * ph))

        ts = np.linspace(0.0, duration, 200)
        if all(_eye_ok(scene, wrist(t)[:3, 3], 0.03) for t in ts):
            return s, scene, head, wrist, K_head, K_wrist
    raise RuntimeError(f'no usable tabletop scene for seeds {seed}..{seed + 49}')


def record_tabletop(out, typestore, seed=TABLETOP['seed'], rate=TABLETOP['rate'],
                    duration=TABLETOP['duration']):
    """Head RGB-D (static, 16UC1 mm) + wrist RGB-D (moving, 32FC1 m, PoseStamped) at `rate`."""
    s, scene, head_T, wrist_T, K_head, K_wrist = _tabletop_rig(seed, duration)
    m = Msgs(typestore)
    n = int(round(duration * rate))
    rng = np.random.default_rng([s, 1])
    stamps = {'head': jittered_stamps(rng, n, rate, 0, 1.5),
              'wrist': jittered_stamps(rng, n, rate, 4_000_000, 1.5)}
    bag = McapBag(out, typestore, {'gt_cameras': 'head,wrist', 'generator':
                                   f'{LIBRARY} tabletop_rgbd_2cam seed={s}'},
                  chunk_size=TABLETOP_CHUNK_SIZE)
    head_view = _render(scene, K_head, head_T)  # static scene, static camera: render once
    for k in range(n):
        gt_Ts = []
        for ci, cam in enumerate(('head', 'wrist')):
            stamp = int(stamps[cam][k])
            if cam == 'head':
                T, K, view = head_T, K_head, head_view
            else:
                T = wrist_T((stamp - T0_NS) / NS)
                K = K_wrist
                view = _render(scene, K, T)
            gt_Ts.append(T)
            frame = f'{cam}_optical_frame'
            srng = np.random.default_rng([s, 2, ci, k % HEAD_DEPTH_DRAWS if cam == 'head' else k])
            sensed = synth.simulate_depth_sensor(view['depth'], view['rgb'], srng, 'realistic',
                                                 normal=view['normal'], K=K)
            mm = quantise_mm(sensed)
            latency = int(srng.uniform(3e6, 12e6))
            bag.add(stamp + latency, f'/{cam}/image_raw', m.image(stamp, frame, view['rgb'],
                                                                  'rgb8'))
            bag.add(stamp + latency + 300_000, f'/{cam}/camera_info',
                    m.camera_info(stamp, frame, K, W, H))
            if cam == 'head':
                depth = m.image(stamp, frame, mm, '16UC1')
            else:
                depth = m.image(stamp, frame, mm_to_32fc1(mm), '32FC1')
            bag.add(stamp + latency + 1_500_000, f'/{cam}/depth/image_raw', depth)
            bag.add(stamp + latency + 2_000_000, f'/{cam}/gt/depth',
                    m.image(stamp, frame, gt_depth(view['depth'], 2.0 ** -13), '32FC1'))
        bag.add(int(stamps['head'][k]) + 20_000_000, '/gt/poses',
                m.pose_array(int(stamps['head'][k]), 'world', gt_Ts))
    # Wrist pose from the arm's kinematics at 30 Hz, its own clock.
    prng = np.random.default_rng([s, 3])
    for j in range(int(round(duration * 30))):
        stamp = T0_NS + int(round(j * NS / 30)) + int(prng.integers(0, 1_000_000))
        bag.add(stamp + 500_000, '/wrist/pose',
                m.pose_stamped(stamp, 'world', wrist_T((stamp - T0_NS) / NS)))
    bag.close()
    params = {
        'cameras': ['head', 'wrist'],
        'image_topic': 'image_raw',
        'camera_info_topic': 'camera_info',
        'depth_topic': 'depth/image_raw',
        'pose_topic': 'pose',
        'world_frame': 'world',
        'slop': 0.03,
        'extrinsics': {'head': pose7(head_T)},
    }
    return params, (f'head RGB-D (static, depth 16UC1 mm) + wrist RGB-D (moving, depth 32FC1 m, '
                    f'wrist/pose PoseStamped 30 Hz), {rate:g} Hz, {duration:g} s, tabletop '
                    f'seed {s}')


# -- room_rgb_3cam ----------------------------------------------------------------------------

ROOM = dict(seed=5, rate=3.0, duration=4.0)


def _room_rig(seed, duration):
    for s in range(seed, seed + 50):
        rng = np.random.default_rng(s)
        scene = synth.sample_scene(rng, 'room')
        Ks = [synth.intrinsics(rng, W, H, (60.0, 80.0)) for _ in range(3)]
        focus = scene.focus
        size = scene.room_hi - scene.room_lo
        if len(scene.objects) < 5:
            continue
        # Two wall-mounted cameras 60 degrees apart, one carried slowly between them.
        reach = float(np.clip(0.4 * np.min(size[:2]), 2.0, 3.5))
        fixed = []
        for az in (-120.0, -60.0):
            T = None
            for dist in np.linspace(reach, 1.0, 6):
                eye = _orbit(focus, dist, 30.0, az)
                eye[2] = min(eye[2], scene.room_hi[2] - 0.3)
                if _eye_ok(scene, eye, 0.1):
                    T = synth.look_at(eye, focus)
                    break
            fixed.append(T)
        if any(T is None for T in fixed):
            continue
        r = 0.8 * reach

        def mobile(t, r=r, focus=focus):
            ph = t / duration
            eye = _orbit(focus, r, 15.0, -105.0 + 30.0 * ph)
            eye[2] = 1.5
            return synth.look_at(eye, focus + np.array([0.2 * np.sin(3 * ph), 0.0, 0.0]),
                                 roll=0.05 * np.sin(4 * ph))

        ts = np.linspace(0.0, duration, 100)
        if all(_eye_ok(scene, mobile(t)[:3, 3], 0.1) for t in ts):
            return s, scene, fixed, mobile, Ks
    raise RuntimeError(f'no usable room scene for seeds {seed}..{seed + 49}')


def record_room(out, typestore, seed=ROOM['seed'], rate=ROOM['rate'],
                duration=ROOM['duration']):
    """Three RGB-only cameras: two fixed (extrinsics in YAML), one moving (pose unknown)."""
    s, scene, fixed, mobile, Ks = _room_rig(seed, duration)
    names = ('cam1', 'cam2', 'cam3')
    m = Msgs(typestore)
    n = int(round(duration * rate))
    rng = np.random.default_rng([s, 1])
    stamps = [jittered_stamps(rng, n, rate, off, 2.0) for off in (0, 3_000_000, 6_000_000)]
    bag = McapBag(out, typestore, {'gt_cameras': ','.join(names), 'generator':
                                   f'{LIBRARY} room_rgb_3cam seed={s}'})
    views = [_render(scene, Ks[i], fixed[i]) for i in range(2)]
    for k in range(n):
        gt_Ts = []
        for ci, cam in enumerate(names):
            stamp = int(stamps[ci][k])
            if ci < 2:
                T, view = fixed[ci], views[ci]
            else:
                T = mobile((stamp - T0_NS) / NS)
                view = _render(scene, Ks[ci], T)
            gt_Ts.append(T)
            frame = f'{cam}_optical_frame'
            latency = int(np.random.default_rng([s, 2, ci, k]).uniform(3e6, 15e6))
            bag.add(stamp + latency, f'/{cam}/image_raw',
                    m.image(stamp, frame, view['rgb'], 'rgb8'))
            bag.add(stamp + latency + 300_000, f'/{cam}/camera_info',
                    m.camera_info(stamp, frame, Ks[ci], W, H))
            bag.add(stamp + latency + 2_000_000, f'/{cam}/gt/depth',
                    m.image(stamp, frame, gt_depth(view['depth'], 2.0 ** -10), '32FC1'))
        bag.add(int(stamps[0][k]) + 30_000_000, '/gt/poses',
                m.pose_array(int(stamps[0][k]), 'world', gt_Ts))
    bag.close()
    params = {
        'cameras': list(names),
        'image_topic': 'image_raw',
        'camera_info_topic': 'camera_info',
        'use_depth': False,
        'world_frame': 'world',
        'slop': 0.05,
        'extrinsics': {names[0]: pose7(fixed[0]), names[1]: pose7(fixed[1])},
    }
    return params, (f'three RGB-only cameras (cam1, cam2 fixed with extrinsics, cam3 moving, '
                    f'pose unknown), {rate:g} Hz, {duration:g} s, no depth, room seed {s}')


# -- driver -----------------------------------------------------------------------------------

def write_params(path, name, params, description):
    doc = {'/**': {'ros__parameters': params}}
    text = (f'# magp_node / magp_replay parameters for bags/{name} (written by '
            f'bags/record_samples.py).\n# {description}\n'
            f'#   magp_replay bags/{name} -o out/{name} --params-file bags/{name}.yaml --eval\n')
    text += yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)
    pathlib.Path(path).write_text(text)


RECORDERS = {
    'tabletop_rgbd_2cam': record_tabletop,
    'room_rgb_3cam': record_room,
}
SQLITE3_COPIES = {'room_rgb_3cam': 'room_rgb_3cam_sqlite3'}


def record(names, out_dir):
    """Record `names` into `out_dir`; return the list of files written (relative)."""
    out_dir = pathlib.Path(out_dir)
    ts = _typestore()
    written = []
    for name in names:
        bag = out_dir / name
        for path in (bag, out_dir / SQLITE3_COPIES.get(name, name)):
            if path.exists():
                shutil.rmtree(path)
        params, desc = RECORDERS[name](bag, ts)
        write_params(out_dir / f'{name}.yaml', name, params, desc)
        written += [bag / 'metadata.yaml', bag / f'{name}.mcap', out_dir / f'{name}.yaml']
        if name in SQLITE3_COPIES:
            dst = out_dir / SQLITE3_COPIES[name]
            copy_to_sqlite3(bag, dst)
            written += sorted(dst.iterdir())
        size = sum(p.stat().st_size for p in bag.iterdir())
        print(f'{name}: {size / 1e6:.1f} MB  ({desc})')
    return [p.relative_to(out_dir) for p in written]


def sha256(path):
    h = hashlib.sha256()
    with open(path, 'rb') as f:
        for block in iter(lambda: f.read(1 << 20), b''):
            h.update(block)
    return h.hexdigest()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('names', nargs='*', metavar='NAME',
                    help=f'bags to record: {", ".join(RECORDERS)} (default: all)')
    ap.add_argument('--out', default=str(ROOT / 'bags'), help='directory (default: bags/)')
    ap.add_argument('--check', action='store_true',
                    help='record into a temporary directory and compare with --out')
    args = ap.parse_args(argv)
    names = args.names or list(RECORDERS)
    unknown = [n for n in names if n not in RECORDERS]
    if unknown:
        ap.error(f'unknown bag(s) {unknown}; known: {list(RECORDERS)}')
    if not args.check:
        record(names, args.out)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        files = record(names, tmp)
        bad = []
        for rel in files:
            mine, theirs = pathlib.Path(tmp) / rel, pathlib.Path(args.out) / rel
            if not theirs.exists() or sha256(mine) != sha256(theirs):
                bad.append(str(rel))
        for rel in bad:
            print(f'DIFFERS: {rel}')
        print('identical' if not bad else f'{len(bad)} file(s) differ')
        return 1 if bad else 0


if __name__ == '__main__':
    sys.exit(main())
