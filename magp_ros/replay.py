"""magp_replay: run a recorded bag through magp_node's pipeline offline, or play it live.

    magp_replay INPUT -o OUTPUT [--params-file config/magp.yaml] [--cameras A B ...]
                [--start SEC] [--duration SEC] [--max-sets N] [--include-inputs] [--eval]
                [--preview PNG] [--overwrite] [--jobs N] [-p NAME=VALUE ...]
    magp_replay --play INPUT [--rate R] [--loop] [--clock] [--topics T ...]

INPUT is a rosbag2 directory (sqlite3 or mcap), a single .db3 / .mcap file, or a ROS 1 .bag
(read with rosbags; opened read-only). Messages go through the very code the live node runs
(`magp_ros.pipeline`: InputAssembler -> Pipeline -> output messages), keyed by their header
stamps as the node's callbacks are; the outputs go into a new rosbag2 mcap bag, receive time
= the input set's stamp, under the node's topic names (`/magp/points`,
`/<camera>/magp/depth`, ...).

Without --params-file, a file `<INPUT>.yaml` next to the bag is used when there is one (the
sample bags in bags/ ship theirs). Without --cameras, the params file's `cameras` are used
when it sets them, else cameras are discovered: every namespace with an Image `image_topic`
and a CameraInfo `camera_info_topic`.

Safety: OUTPUT is written as `OUTPUT.incomplete/` and renamed when done, so an interrupted
run never leaves a bag that looks complete; an existing OUTPUT is replaced only with
--overwrite. A damaged input (truncated mcap, corrupt chunk, undecodable messages) is
processed as far as it can be read, the damage reported, and the exit status is 1.

Speed: with --jobs N (by default 2 on a CPU with 2+ cores for a bag of 150 sets or more) the
sets run through N worker processes side by side (`magp_ros.workers`); the outputs are the
same bytes, in the same order.

Exit status: 0 done; 1 damaged input, nothing processed, or a worker process died; 2 bad
arguments, refused (OUTPUT exists), or the model does not load; 130 interrupted.
"""

import argparse
import heapq
import importlib
import json
import math
import os
import pathlib
import queue
import shutil
import signal
import sys
import threading
import time
from collections import Counter, defaultdict, deque

import numpy as np

__all__ = ['BagInput', 'BagOutput', 'InputError', 'OutputExists', 'discover_cameras', 'main',
           'replay', 'play']

NS = 1_000_000_000
EXIT_OK, EXIT_DAMAGED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
INCOMPLETE_SUFFIX = '.incomplete'
QUEUE_MESSAGES = 64  # output messages waiting for the writer thread (a few sets)
# Salvaged mcap files are read in file order; writers may group messages (ours group by topic
# within 1 s windows), so messages are re-ordered over this much receive time.
SALVAGE_REORDER_NS = 3 * NS


class InputError(Exception):
    """The input bag cannot be opened at all."""


class OutputExists(Exception):
    """OUTPUT exists and --overwrite was not given."""


def _jazzy():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


# =============================================================================================
# Reading
# =============================================================================================

class BagInput:
    """A bag opened read-only: topics, time range and raw messages in receive-time order.

    ``damage`` lists what could not be read (the reader stops there, or skips the damaged
    chunk when it can); everything before it is delivered.
    """

    def __init__(self, path):
        self.path = pathlib.Path(path)
        if not self.path.exists():
            raise InputError(f'{self.path}: no such file or directory')
        self.damage = []
        self.custom_data = {}
        self._salvage = None
        self._reader = None
        self._jazzy = None
        self._same_def = {}
        target = self._resolve()
        self._target = target
        from rosbags.highlevel import AnyReader
        try:
            self._reader = AnyReader([target])
            self._reader.open()
        except Exception as exc:  # noqa: BLE001 - any reader failure: try salvage or report
            self._reader = None
            mcap_file = self._mcap_file(target)
            if mcap_file is None:
                raise InputError(f'{self.path}: cannot be read: {exc}') from None
            self.damage.append(f'{mcap_file.name}: {exc} (index unusable; reading the file '
                               'record by record)')
            self._salvage = _McapSalvage(mcap_file, self.damage)
        self._describe()

    # -- opening ------------------------------------------------------------------------------

    def _resolve(self):
        """The path AnyReader opens: a rosbag2 directory, or a single storage file."""
        p = self.path
        if p.is_dir():
            meta = p / 'metadata.yaml'
            if meta.exists():
                self._read_custom(meta)
                return p
            files = sorted(list(p.glob('*.mcap')) + list(p.glob('*.db3')))
            if len(files) == 1:
                self.damage.append(f'{p}: no metadata.yaml; reading {files[0].name} directly')
                return files[0]
            raise InputError(f'{p}: not a rosbag2 directory (no metadata.yaml, and '
                             f'{len(files)} .mcap/.db3 files)')
        if p.suffix not in ('.mcap', '.db3', '.bag'):
            raise InputError(f'{p}: unknown bag format {p.suffix!r} (expected a rosbag2 '
                             'directory, .mcap, .db3 or a ROS 1 .bag)')
        return p

    def _read_custom(self, meta):
        import yaml
        try:
            info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
            self.custom_data = dict(info.get('custom_data') or {})
        except Exception:  # noqa: BLE001 - custom data is optional; the reader reports the rest
            self.custom_data = {}

    def _mcap_file(self, target):
        if target.suffix == '.mcap':
            return target
        if target.is_dir():
            files = sorted(target.glob('*.mcap'))
            if len(files) == 1:
                return files[0]
        return None

    def _describe(self):
        if self._reader is not None:
            r = self._reader
            self.ros1 = not r.is2
            self.typestore = r.typestore
            self.topics = {}
            self.counts = Counter()
            for c in r.connections:
                self.topics[c.topic] = c.msgtype
                self.counts[c.topic] += c.msgcount
            self.start_ns = r.start_time if r.message_count else 0
            self.end_ns = r.end_time if r.message_count else 0
            if self.ros1:
                self.format = 'ROS 1 bag'
            else:
                storage = 'mcap' if any(
                    str(p).endswith('.mcap') or (p.is_dir() and list(p.glob('*.mcap')))
                    for p in r.paths) else 'sqlite3'
                self.format = f'rosbag2 {storage}'
        else:
            s = self._salvage
            self.ros1 = False
            self.typestore = s.typestore
            self.topics = dict(s.topics)
            self.counts = Counter(s.counts)
            self.start_ns, self.end_ns = s.start_ns, s.end_ns
            self.format = 'rosbag2 mcap (salvaged)'

    def close(self):
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # -- reading ------------------------------------------------------------------------------

    def messages(self, topics=None, start_ns=None, stop_ns=None):
        """Yield (topic, msgtype, log_ns, raw) for `topics` (None = all) in [start, stop)."""
        wanted = None if topics is None else set(topics)
        if self._salvage is not None:
            yield from self._salvage.messages(wanted, start_ns, stop_ns)
            return
        r = self._reader
        conns = [c for c in r.connections if wanted is None or c.topic in wanted]
        if not conns:
            return
        last_ns, at_last = None, set()
        try:
            for c, log_ns, raw in r.messages(connections=conns, start=start_ns, stop=stop_ns):
                if log_ns != last_ns:
                    last_ns, at_last = log_ns, set()
                at_last.add((c.topic, bytes(raw[:64])))
                yield c.topic, c.msgtype, log_ns, raw
        except Exception as exc:  # noqa: BLE001 - damage mid-file: report, salvage what's left
            where = '' if last_ns is None else f' after {(last_ns - self.start_ns) / NS:.3f} s'
            mcap_file = self._mcap_file(self._target)
            if mcap_file is None:
                self.damage.append(f'{self.path}: read error{where}: {exc}; stopped there')
                return
            self.damage.append(f'{mcap_file.name}: read error{where}: {exc}; reading the rest '
                               'record by record')
            salvage = _McapSalvage(mcap_file, self.damage, typestore=self.typestore)
            for topic, msgtype, log_ns, raw in salvage.messages(wanted, start_ns, stop_ns):
                if last_ns is not None and (log_ns < last_ns or (
                        log_ns == last_ns and (topic, bytes(raw[:64])) in at_last)):
                    continue  # delivered before the error
                yield topic, msgtype, log_ns, raw

    def deserialize(self, raw, msgtype):
        """Raw bytes -> message object (a rosbags class; ROS 2 fields also for ROS 1 input).

        Raises on malformed data."""
        if self.ros1:
            return ros1_to_ros2(self.typestore.deserialize_ros1(raw, msgtype), self.jazzy)
        return self.typestore.deserialize_cdr(raw, msgtype)

    @property
    def jazzy(self):
        if self._jazzy is None:
            self._jazzy = _jazzy()
        return self._jazzy

    def to_cdr(self, raw, msgtype):
        """Raw bytes -> ROS 2 CDR bytes (the same bytes for rosbag2 input)."""
        if self.ros1:
            return bytes(self.jazzy.serialize_cdr(self.deserialize(raw, msgtype), msgtype))
        return raw

    def cdr_is_jazzy(self, msgtype):
        """Whether this bag's raw `msgtype` messages are CDR of Jazzy's definition, so that
        they can be handed on without serialising them again."""
        ok = self._same_def.get(msgtype)
        if ok is None:
            try:
                ok = not self.ros1 and (self.typestore.hash_rihs01(msgtype) ==
                                        self.jazzy.hash_rihs01(msgtype))
            except Exception:  # noqa: BLE001 - a type either store lacks: serialise it
                ok = False
            self._same_def[msgtype] = ok
        return ok

    def msgdef(self, msgtype):
        """(ROS 2 message definition text, RIHS01 hash) of `msgtype` as `to_cdr` writes it."""
        ts = self.jazzy if self.ros1 else self.typestore
        return ts.generate_msgdef(msgtype, ros_version=2)[0], ts.hash_rihs01(msgtype)


def ros1_to_ros2(obj, typestore):
    """A ROS 1 message (rosbags object) as the ROS 2 class of the same type in `typestore`:
    fields matched by name regardless of case (CameraInfo K -> k), ROS 1-only fields
    (Header.seq) dropped. Raises ValueError when a ROS 2 field has no ROS 1 counterpart."""
    msgtype = obj.__msgtype__
    cls = typestore.types.get(msgtype)
    if cls is None:
        raise ValueError(f'{msgtype} has no ROS 2 equivalent')
    src = {name.lower(): name for name in obj.__dataclass_fields__ if name != '__msgtype__'}
    kw = {}
    for name in cls.__dataclass_fields__:
        if name == '__msgtype__':
            continue
        s = src.get(name.lower())
        if s is None:
            raise ValueError(f'{msgtype}: the ROS 1 message has no field {name!r}')
        kw[name] = _ros1_value(getattr(obj, s), typestore)
    return cls(**kw)


def _ros1_value(v, typestore):
    if hasattr(v, '__dataclass_fields__') and hasattr(v, '__msgtype__'):
        return ros1_to_ros2(v, typestore)
    if isinstance(v, list):
        return [_ros1_value(x, typestore) for x in v]
    return v


class _McapSalvage:
    """Reads an mcap file record by record, for files whose footer, summary or index is
    missing or damaged (a recording cut short): every intact chunk and message is used."""

    def __init__(self, path, damage, typestore=None):
        from rosbags.typesys import Stores, get_typestore
        self.path = pathlib.Path(path)
        self.damage = damage
        self._reported = set(damage)
        self.typestore = typestore or get_typestore(Stores.EMPTY)
        self._own_types = typestore is None
        self.channels = {}   # channel id -> (topic, msgtype)
        self.topics = {}
        self.counts = Counter()
        self.start_ns, self.end_ns = 0, 0
        lo, hi = None, None
        for kind, rec in self._records():
            if kind == 'message' and rec.channel_id in self.channels:
                topic = self.channels[rec.channel_id][0]
                self.counts[topic] += 1
                lo = rec.log_time if lo is None else min(lo, rec.log_time)
                hi = rec.log_time if hi is None else max(hi, rec.log_time)
        if lo is not None:
            self.start_ns, self.end_ns = lo, hi + 1

    def _damaged(self, text):
        if text not in self._reported:
            self._reported.add(text)
            self.damage.append(text)

    def _schema(self, rec):
        if not self._own_types or not rec.data:
            return
        from rosbags.typesys import get_types_from_idl, get_types_from_msg
        try:
            text = rec.data.decode()
            if rec.encoding == 'ros2msg':
                self.typestore.register(get_types_from_msg(text, rec.name))
            elif rec.encoding == 'ros2idl':
                self.typestore.register(get_types_from_idl(text))
        except Exception as exc:  # noqa: BLE001 - a bad schema only loses its topics
            self._damaged(f'{self.path.name}: schema {rec.name!r} unusable: {exc}')

    def _records(self):
        from mcap.exceptions import EndOfFile
        from mcap.records import Channel, Chunk, Message, Schema
        from mcap.stream_reader import StreamReader, breakup_chunk
        schemas = {}
        with open(self.path, 'rb') as f:
            records = StreamReader(f, emit_chunks=True, record_size_limit=1 << 31).records
            while True:
                offset = f.tell()
                try:
                    rec = next(records)
                except StopIteration:
                    return
                except EndOfFile:
                    self._damaged(f'{self.path.name}: ends inside a record near byte {offset} '
                                  '(truncated file); everything before it was read')
                    return
                except Exception as exc:  # noqa: BLE001 - unreadable from here on
                    self._damaged(f'{self.path.name}: unreadable near byte {offset}: {exc}; '
                                  'everything before it was read')
                    return
                inner = [rec]
                if isinstance(rec, Chunk):
                    try:
                        inner = breakup_chunk(rec, validate_crc=True)
                    except Exception as exc:  # noqa: BLE001 - skip this chunk only
                        self._damaged(f'{self.path.name}: chunk near byte {offset} '
                                      f'({rec.message_start_time}..{rec.message_end_time} ns) '
                                      f'is damaged ({exc}); its messages are lost')
                        continue
                for r in inner:
                    if isinstance(r, Schema):
                        if r.id not in schemas:
                            schemas[r.id] = r
                            self._schema(r)
                    elif isinstance(r, Channel):
                        if r.id not in self.channels and r.schema_id in schemas:
                            msgtype = schemas[r.schema_id].name
                            self.channels[r.id] = (r.topic, msgtype)
                            self.topics[r.topic] = msgtype
                        yield 'channel', r
                    elif isinstance(r, Message):
                        yield 'message', r

    def messages(self, wanted, start_ns, stop_ns):
        heap, seq, horizon = [], 0, None
        for kind, rec in self._records():
            if kind != 'message' or rec.channel_id not in self.channels:
                continue
            topic, msgtype = self.channels[rec.channel_id]
            t = rec.log_time
            if (wanted is not None and topic not in wanted) or (
                    start_ns is not None and t < start_ns) or (stop_ns is not None and t >= stop_ns):
                continue
            heapq.heappush(heap, (t, seq, topic, msgtype, rec.data))
            seq += 1
            horizon = t if horizon is None else max(horizon, t)
            while heap and heap[0][0] < horizon - SALVAGE_REORDER_NS:
                t0, _, tp, mt, data = heapq.heappop(heap)
                yield tp, mt, t0, data
        while heap:
            t0, _, tp, mt, data = heapq.heappop(heap)
            yield tp, mt, t0, data


# =============================================================================================
# Cameras and topics
# =============================================================================================

IMAGE = 'sensor_msgs/msg/Image'
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
# Message types each input kind may have (what the pipeline can read); a topic of another type
# under an input's name is not used: its messages would reach the adapters as the wrong thing.
INPUT_MSGTYPES = {
    'image': (IMAGE,), 'depth': (IMAGE,), 'camera_info': (CAMERA_INFO,),
    'pose': ('geometry_msgs/msg/PoseStamped', 'geometry_msgs/msg/PoseWithCovarianceStamped',
             'geometry_msgs/msg/TransformStamped'),
}


def _rel(topic):
    return topic.lstrip('/')


def discover_cameras(topics, params):
    """Namespaces with an Image `image_topic` and a CameraInfo `camera_info_topic`, sorted.

    ``topics``: bag topic -> msgtype. A namespace whose image topic is another camera's depth
    topic is not a camera of its own.
    """
    rel = {_rel(t): mt for t, mt in topics.items()}
    image, info = params.image_topic.strip('/'), params.camera_info_topic.strip('/')
    found = []
    for t, mt in rel.items():
        if mt != IMAGE or not (t == image or t.endswith('/' + image)):
            continue
        ns = t[:-len(image)].rstrip('/')
        if not ns:
            continue
        if rel.get(f'{ns}/{info}') == CAMERA_INFO:
            found.append(ns)
    depth = params.depth_topic.strip('/')
    depth_topics = {f'{ns}/{depth}' for ns in found}
    return sorted(ns for ns in found if f'{ns}/{image}' not in depth_topics)


def _input_topics(params, topics, warn=None):
    """Bag topic -> (camera, kind) for the inputs the node would subscribe to. A topic of the
    wrong message type is left out (and passed to ``warn``)."""
    by_rel = {_rel(t): t for t in topics}
    out = {}
    for cam in params.cameras:
        for kind in params.input_kinds():
            bag_topic = by_rel.get(_rel(params.topic(cam, kind)))
            if bag_topic is None:
                continue
            if topics[bag_topic] not in INPUT_MSGTYPES[kind]:
                if warn is not None:
                    warn(f'magp_replay: {bag_topic} is {topics[bag_topic]}, expected '
                         f'{" or ".join(INPUT_MSGTYPES[kind])} for {cam} {kind}; not used')
                continue
            out[bag_topic] = (cam, kind)
    return out


# =============================================================================================
# Writing
# =============================================================================================

def _fast_zstd(writer, compression):
    """zstd level 1 for the mcap chunks instead of rosbags' default 3: on the node's outputs
    (packed clouds, float depth; 2x640x480) 1.52x smaller instead of 1.61x, in a third of the
    time (17.6 against 54 ms a set), and compressing is the replay's largest cost after the
    model. Readers need no
    setting: the level is not part of the format. Left as it is where rosbags' writer does
    not look as expected."""
    import functools
    storage = getattr(writer, 'storage', None)
    if compression != 'zstd' or getattr(storage, 'compression', None) != 'zstd':
        return
    try:
        from rosbags.rosbag2 import storage_mcap
        compress = storage_mcap.zstd.compress
    except (ImportError, AttributeError):
        return
    if getattr(storage, 'compressor', None) is compress:
        storage.compressor = functools.partial(compress, level=1)


class BagOutput:
    """A rosbag2 mcap bag written under ``<path>.incomplete/`` and renamed by `commit`."""

    def __init__(self, path, overwrite=False, typestore=None, compression='zstd'):
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
        self.path = pathlib.Path(path)
        if self.path.name in ('', '.', '..'):
            raise ValueError(f'output {path!r} needs a name')
        if self.path.exists() and not overwrite:
            raise OutputExists(f'{self.path} exists; pass --overwrite to replace it')
        self.ts = typestore or _jazzy()
        self.tmp = self.path.parent / (self.path.name + INCOMPLETE_SUFFIX)
        if self.tmp.exists():
            shutil.rmtree(self.tmp)  # left by a run that was killed
        self.tmp.mkdir(parents=True)
        (self.tmp / 'INCOMPLETE').write_text(
            'magp_replay was writing here and did not finish; this is not a usable bag.\n')
        self._writer = Writer(self.tmp / self.path.name, version=8,
                              storage_plugin=StoragePlugin.MCAP)
        if compression == 'zstd':
            # STORAGE = mcap chunk compression: Foxglove and rosbag2 read it directly.
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        elif compression != 'none':
            raise ValueError(f'compression {compression!r}: expected zstd or none')
        self._writer.open()
        _fast_zstd(self._writer, compression)
        self._conns = {}
        self.counts = Counter()
        self.done = False
        # Serialising and compressing a set's outputs (~40 ms with zstd) overlaps the next set's
        # model on a writer thread; a bounded queue keeps memory flat (a few sets).
        self._queue = queue.Queue(maxsize=QUEUE_MESSAGES)
        self._error = None
        self._thread = threading.Thread(target=self._drain, name='magp_replay_writer', daemon=True)
        self._thread.start()

    def _drain(self):
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self._error is not None:
                continue                      # failed: discard the rest, the main thread raises
            try:
                topic, msgtype, log_ns, msg, cdr, msgdef = item
                if cdr is None:
                    cdr = self.ts.serialize_cdr(msg, msgtype)
                self._writer.write(self._conn(topic, msgtype, msgdef), log_ns, cdr)
            except BaseException as exc:  # noqa: BLE001 - re-raised in the main thread
                self._error = exc

    def _put(self, item):
        if self._error is not None:
            raise self._error
        if not self._thread.is_alive():
            raise RuntimeError('magp_replay: the output writer stopped')
        self._queue.put(item)

    def _stop(self):
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()

    def _conn(self, topic, msgtype, msgdef=None):
        conn = self._conns.get(topic)
        if conn is None:
            if msgdef is None:
                conn = self._writer.add_connection(topic, msgtype, typestore=self.ts)
            else:
                conn = self._writer.add_connection(topic, msgtype, msgdef=msgdef[0],
                                                   rihs01=msgdef[1])
            self._conns[topic] = conn
        elif conn.msgtype != msgtype:
            raise ValueError(f'topic {topic} carries {conn.msgtype}, not {msgtype}')
        return conn

    def write(self, topic, msg, log_ns):
        """Queue `msg` for writing; the message must not change afterwards."""
        self._put((topic, msg.__msgtype__, int(log_ns), msg, None, None))
        self.counts[topic] += 1

    def write_raw(self, topic, msgtype, cdr, log_ns, msgdef=None):
        if msgdef is None and msgtype not in self.ts.types:
            raise ValueError(f'{msgtype} needs its message definition')
        self._put((topic, msgtype, int(log_ns), None, cdr,
                   None if msgtype in self.ts.types else msgdef))
        self.counts[topic] += 1

    def commit(self):
        """Finish the bag and move it to `path` (replacing an old one)."""
        self._stop()
        if self._error is not None:
            raise self._error
        self._writer.close()
        old = None
        if self.path.exists() or self.path.is_symlink():
            old = self.path.parent / (self.path.name + '.old')
            if old.exists():
                shutil.rmtree(old) if old.is_dir() else old.unlink()
            self.path.rename(old)
        (self.tmp / self.path.name).rename(self.path)
        shutil.rmtree(self.tmp)
        if old is not None:
            shutil.rmtree(old) if old.is_dir() and not old.is_symlink() else old.unlink()
        self.done = True

    def abort(self):
        """Drop everything written (interrupted or failed run)."""
        if self.done:
            return
        self._error = self._error or RuntimeError('aborted')   # the writer discards the rest
        self._stop()
        try:
            self._writer.abort()
        finally:
            shutil.rmtree(self.tmp, ignore_errors=True)
        self.done = True

    def size(self):
        return sum(p.stat().st_size for p in self.path.rglob('*') if p.is_file())


def _atomic_write(path, text):
    path = pathlib.Path(path)
    tmp = path.with_name(path.name + INCOMPLETE_SUFFIX)
    tmp.write_text(text)
    tmp.replace(path)


# =============================================================================================
# Evaluation against ground truth (<camera>/gt/depth, gt/poses)
# =============================================================================================

class Evaluator:
    """Matches each processed set with the bag's ground truth and accumulates the metrics of
    `magp_ros.eval` (per set, pooling the pixels of all views; then the mean over sets)."""

    GT_WAIT_NS = 2 * NS

    def __init__(self, bag, params):
        self.params = params
        self.cameras = list(params.cameras)
        by_rel = {_rel(t): t for t in bag.topics}
        self.depth_topics = {}
        for cam in self.cameras:
            t = by_rel.get(f'{cam}/gt/depth')
            if t is not None and bag.topics[t] == IMAGE:
                self.depth_topics[t] = cam
        t = by_rel.get('gt/poses')
        self.poses_topic = t if t is not None and bag.topics[t] == \
            'geometry_msgs/msg/PoseArray' else None
        order = bag.custom_data.get('gt_cameras')
        self.gt_order = [c.strip() for c in order.split(',')] if order else list(self.cameras)
        self.missing = [f'{c}/gt/depth' for c in self.cameras
                        if c not in self.depth_topics.values()]
        if self.poses_topic is None:
            self.missing.append('gt/poses')
        unknown = [c for c in self.cameras if c not in self.gt_order]
        if unknown and self.poses_topic is not None:
            self.missing.append(f'gt/poses entries for {unknown}')
        self.gt_depth = {cam: deque(maxlen=64) for cam in self.cameras}  # (stamp, msg)
        self.gt_poses = deque(maxlen=64)
        self.pending = deque()
        self.records = []
        self.unmatched = 0
        self.latest_ns = 0

    @property
    def usable(self):
        return not self.missing

    @property
    def topics(self):
        return list(self.depth_topics) + ([self.poses_topic] if self.poses_topic else [])

    def add_gt(self, topic, msg, log_ns):
        import msg_adapters
        stamp = msg_adapters.stamp_to_ns(msg.header.stamp)
        if topic == self.poses_topic:
            self.gt_poses.append((stamp, msg))
        else:
            self.gt_depth[self.depth_topics[topic]].append((stamp, msg))
        self.latest_ns = max(self.latest_ns, log_ns)
        self._resolve(final=False)

    def add_result(self, input_set, result, log_ns):
        """Keep what the metrics need from a processed set (decoded from its messages)."""
        import msg_adapters
        out = dict(result)
        views = []
        for cam in input_set.cameras:
            depth = msg_adapters.depth_to_metres(out[f'{cam.name}/magp/depth'])
            K = msg_adapters.camera_info_to_intrinsics(out[f'{cam.name}/magp/camera_info'])[0]
            K_gt = None
            if cam.camera_info is not None:
                try:
                    K_gt = msg_adapters.camera_info_to_intrinsics(cam.camera_info)[0]
                except (msg_adapters.MessageFormatError, ValueError):
                    K_gt = None
            views.append((cam.name, cam.stamp_ns, depth, K, K_gt))
        poses = out['magp/poses']
        Ts = [msg_adapters.pose_to_matrix(p) for p in poses.poses]
        self.pending.append((input_set.stamp_ns, views, Ts, poses.header.frame_id))
        self.latest_ns = max(self.latest_ns, log_ns)
        self._resolve(final=False)

    @staticmethod
    def _nearest(buf, stamp, slop):
        best = None
        for s, msg in buf:
            d = abs(s - stamp)
            if d <= slop and (best is None or d < best[0]):
                best = (d, msg)
        return None if best is None else best[1]

    def _resolve(self, final):
        slop = max(self.params.slop_ns, 1_000_000)
        while self.pending:
            stamp, views, Ts, frame = self.pending[0]
            gts = [self._nearest(self.gt_depth[name], s, slop) for name, s, *_ in views]
            pose = self._nearest(self.gt_poses, stamp, slop)
            if any(g is None for g in gts) or pose is None:
                if final or self.latest_ns - stamp > self.GT_WAIT_NS:
                    self.pending.popleft()
                    self.unmatched += 1
                    continue
                return
            self.pending.popleft()
            self._score(views, Ts, frame, gts, pose)

    def finish(self):
        self._resolve(final=True)

    def _score(self, views, Ts, frame, gts, pose_msg):
        import msg_adapters
        from magp_ros.eval import backproject, depth_metrics, point_metrics
        gt_T = {}
        for name, p in zip(self.gt_order, pose_msg.poses):
            gt_T[name] = msg_adapters.pose_to_matrix(p)
        if any(v[0] not in gt_T for v in views):
            self.unmatched += 1  # gt/poses shorter than gt_cameras says
            return
        preds, gtd, P, Pg, C = [], [], [], [], []
        per_cam = {}
        same_frame = frame.lstrip('/') == pose_msg.header.frame_id.lstrip('/')
        T0_inv = np.linalg.inv(gt_T[views[0][0]])
        for (name, _, d, K, K_gt), T, g in zip(views, Ts, gts):
            dg = msg_adapters.depth_to_metres(g)
            if dg.shape != d.shape:
                import cv2
                d = cv2.resize(d, (dg.shape[1], dg.shape[0]), interpolation=cv2.INTER_NEAREST)
                K = None
            preds.append(d)
            gtd.append(dg)
            per_cam[name] = depth_metrics(d, dg)
            if K is None or K_gt is None:
                continue
            Tg = gt_T[name]
            if not same_frame:
                Tg = T0_inv @ Tg  # no known pose: outputs are in camera 0's frame
            P.append(backproject(np.nan_to_num(d, nan=0.0), K, T))
            P[-1][~(np.isfinite(d) & (d > 0))] = np.nan
            Pg.append(backproject(dg, K_gt, Tg))
            C.append(np.broadcast_to(Tg[:3, 3], dg.shape + (3,)))
        rec = {'stamp_ns': views[0][1], 'depth': depth_metrics(np.stack(preds), np.stack(gtd)),
               'per_camera': per_cam}
        if P:
            mask = np.isfinite(np.stack(gtd)[:len(P)]) & (np.stack(gtd)[:len(P)] > 0)
            rec['points'] = point_metrics(np.stack(P), np.stack(Pg), np.stack(C), mask=mask)
        self.records.append(rec)

    def summary(self):
        def mean(recs, key, sub=None):
            vals = defaultdict(list)
            for r in recs:
                m = r.get(key) if sub is None else r['per_camera'].get(sub)
                if not m:
                    continue
                for k, v in m.items():
                    if k != 'n' and v is not None and math.isfinite(v):
                        vals[k].append(v)
                vals['n'].append(m.get('n', 0))
            if not vals:
                return None
            out = {k: float(np.mean(v)) for k, v in vals.items() if k != 'n'}
            out['pixels'] = int(np.sum(vals['n']))
            return out
        return {
            'sets_evaluated': len(self.records),
            'sets_without_ground_truth': self.unmatched,
            'depth': mean(self.records, 'depth'),
            'points': mean(self.records, 'points'),
            'per_camera': {c: mean(self.records, None, c) for c in self.cameras},
        }


def metrics_markdown(summary):
    rows = [('depth', summary['depth']), ('points', summary['points'])]
    rows += [(f'depth, {c}', m) for c, m in summary['per_camera'].items()]
    lines = ['| metric | Abs (m) | AbsRel | δ<1.03 | δ<1.25 |', '|---|---|---|---|---|']
    for name, m in rows:
        if m:
            lines.append(f'| {name} | {m["abs"]:.4f} | {m["absrel"]:.4f} | {m["d1.03"]:.3f} | '
                         f'{m["d1.25"]:.3f} |')
        else:
            lines.append(f'| {name} | - | - | - | - |')
    return '\n'.join(lines)


# =============================================================================================
# Preview image
# =============================================================================================

class Preview:
    """Colour | predicted depth per camera, and a top view of the fused cloud, as one PNG."""

    def __init__(self, target_index, world_frame='world'):
        self.target = max(0, int(target_index))
        self.world_frame = world_frame.lstrip('/')
        self.data = None
        self.index = -1

    def offer(self, index, input_set, result):
        if self.data is not None and index > self.target:
            return
        import msg_adapters
        out = dict(result)
        views = []
        for cam in input_set.cameras:
            rgb = np.array(msg_adapters.image_to_rgb(cam.image))
            depth = np.array(msg_adapters.depth_to_metres(out[f'{cam.name}/magp/depth']))
            K = msg_adapters.camera_info_to_intrinsics(out[f'{cam.name}/magp/camera_info'])[0]
            views.append((cam.name, rgb, depth, K))
        poses = out['magp/poses']
        Ts = [msg_adapters.pose_to_matrix(p) for p in poses.poses]
        self.data = (input_set.stamp_ns, views, Ts, poses.header.frame_id)
        self.index = index

    def write(self, path, caption='', t0_ns=0):
        import cv2
        from magp_ros.eval import backproject
        if self.data is None:
            return False
        stamp, views, Ts, frame = self.data
        th, tw = 240, 320
        rows = []
        pts, cols = [], []
        for (name, rgb, d, K), T in zip(views, Ts):
            ok = np.isfinite(d) & (d > 0)
            # Per camera range: a wrist camera at 0.3 m and a head camera at 2 m both show.
            lo, hi = np.percentile(d[ok], [2, 98]) if ok.any() else (0.0, 1.0)
            hi = max(hi, lo + 1e-3)
            norm = np.clip((np.nan_to_num(d, nan=hi) - lo) / (hi - lo), 0, 1)
            dv = cv2.applyColorMap((255 * (1 - norm)).astype(np.uint8), cv2.COLORMAP_TURBO)
            dv[~ok] = 0
            colour = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
            if colour.shape[:2] != d.shape:
                colour = cv2.resize(colour, (d.shape[1], d.shape[0]))
            row = np.hstack([cv2.resize(colour, (tw, th)), cv2.resize(dv, (tw, th))])
            _label(row, f'{name}: colour', 6, 18)
            _label(row, f'predicted depth {lo:.2f}-{hi:.2f} m', tw + 6, 18)
            rows.append(row)
            P = backproject(np.where(ok, d, 0.0), K, T)[ok]
            pts.append(P[::2])
            cols.append(colour[ok][::2])
        left = np.vstack(rows)
        top = _top_view(np.concatenate(pts), np.concatenate(cols), Ts, left.shape[0],
                        z_up=frame.lstrip('/') == self.world_frame)
        _label(top, f'fused cloud, top view ({frame})', 6, 18)
        img = np.hstack([left, top])
        text = f'set at {(stamp - t0_ns) / NS:.3f} s' + (f'   {caption}' if caption else '')
        bar = np.full((26, img.shape[1], 3), 32, np.uint8)
        _label(bar, text, 6, 18)
        img = np.vstack([img, bar])
        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        ok, buf = cv2.imencode('.png', img)
        if not ok:
            raise ValueError(f'could not encode {path}')
        tmp = path.with_name(path.name + INCOMPLETE_SUFFIX)
        tmp.write_bytes(buf.tobytes())
        tmp.replace(path)
        return True


def _label(img, text, x, y):
    import cv2
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.42
    (w, h), base = cv2.getTextSize(text, font, scale, 1)
    x0, y0 = max(0, x - 3), max(0, y - h - 4)
    img[y0:y + base + 2, x0:x + w + 3] //= 3  # darken behind the text so it reads anywhere
    cv2.putText(img, text, (x, y), font, scale, (255, 255, 255), 1, cv2.LINE_AA)


def _top_view(points, colours, Ts, size, z_up=True):
    """Orthographic view from above (world z up), highest point per pixel; cameras marked."""
    import cv2
    img = np.full((size, size, 3), 24, np.uint8)
    ok = np.isfinite(points).all(axis=1)
    points, colours = points[ok], colours[ok]
    if not len(points):
        return img
    if z_up:
        a, b, h = points[:, 0], points[:, 1], points[:, 2]
        cams = [(T[0, 3], T[1, 3]) for T in Ts]
    else:  # optical frame: x right, z forward, -y up
        a, b, h = points[:, 0], points[:, 2], -points[:, 1]
        cams = [(T[0, 3], T[2, 3]) for T in Ts]
    lo = np.percentile(np.stack([a, b], 1), 1, axis=0)
    hi = np.percentile(np.stack([a, b], 1), 99, axis=0)
    ca, cb = np.array(cams).T
    lo = np.minimum(lo, [ca.min(), cb.min()])
    hi = np.maximum(hi, [ca.max(), cb.max()])
    span = float(max(hi - lo)) * 1.08 + 1e-6
    mid = (lo + hi) / 2
    scale = (size - 1) / span

    def px(u, v):
        return ((u - mid[0]) * scale + size / 2, size / 2 - (v - mid[1]) * scale)

    x, y = px(a, b)
    x, y = np.round(x).astype(np.int64), np.round(y).astype(np.int64)
    inside = (x >= 0) & (x < size) & (y >= 0) & (y < size)
    x, y, h, c = x[inside], y[inside], h[inside], colours[inside]
    order = np.lexsort((h, y * size + x))  # by pixel, then height: keep the highest
    key = (y * size + x)[order]
    last = np.r_[key[1:] != key[:-1], True]
    sel = order[last]
    img[y[sel], x[sel]] = c[sel]
    for i, (u, v) in enumerate(cams):
        cx, cy = px(u, v)
        cv2.circle(img, (int(cx), int(cy)), 5, (0, 255, 255), 2)
        _label(img, str(i), int(cx) + 7, int(cy) + 5)
    return img


# =============================================================================================
# Replay
# =============================================================================================

class _Interrupted(BaseException):
    """SIGTERM, raised in the main thread wherever it is: a BaseException like
    KeyboardInterrupt, so that no `except Exception` on the way (a set that fails is skipped
    and counted) takes it for a bad set and carries on."""


def _on_sigterm(signum, frame):
    raise _Interrupted()


def _load_params(args, bag_path):
    from magp_ros import params as P
    source = None
    path = args.params_file
    if path is None:
        sibling = pathlib.Path(str(bag_path).rstrip('/') + '.yaml')
        if sibling.is_file():
            path, source = sibling, f'{sibling} (found next to the bag)'
    if path is None:
        params = P.Params()
        source = 'defaults (no --params-file)'
    else:
        params = P.load_params_file(path)
        source = source or str(path)
    values = params.to_dict()
    for item in args.param or ():
        if '=' not in item:
            raise ValueError(f'--param {item!r}: expected NAME=VALUE')
        import yaml
        name, text = item.split('=', 1)
        values[name.strip()] = yaml.safe_load(text)
    return P.Params.from_dict(values, ignored=params.ignored), source


def _with_cameras(params, cameras):
    from magp_ros.params import EXTRINSICS_PREFIX, Params
    values = params.to_dict()
    values['cameras'] = list(cameras)
    for name in [k for k in values if k.startswith(EXTRINSICS_PREFIX)]:
        if name[len(EXTRINSICS_PREFIX):] not in cameras:
            del values[name]
    return Params.from_dict(values, ignored=params.ignored)


def _say(*a):
    print(*a, flush=True)


def _warn(*a):
    print(*a, file=sys.stderr, flush=True)


def replay(args):
    """Run the replay for parsed `args`; returns (exit status, stats dict)."""
    from magp_ros.params import Params
    from magp_ros.pipeline import InputAssembler, Pipeline, SkippedSet, make_reconstructor
    from magp_ros import workers
    import msg_adapters

    t_start = time.perf_counter()
    stats = {'sets_found': 0, 'sets_processed': 0, 'sets_skipped': 0}
    try:
        bag = BagInput(args.input)
    except InputError as exc:
        _warn(f'magp_replay: {exc}')
        return EXIT_DAMAGED, stats
    with bag:
        _say(f'input: {bag.path} ({bag.format}, {(bag.end_ns - bag.start_ns) / NS:.1f} s, '
             f'{sum(bag.counts.values())} messages, {len(bag.topics)} topics)')
        try:
            params, source = _load_params(args, bag.path)
        except (ValueError, OSError) as exc:
            _warn(f'magp_replay: {exc}')
            return EXIT_USAGE, stats
        _say(f'params: {source}')
        if params.ignored:
            _say(f'  not magp_node parameters, ignored: {", ".join(params.ignored)}')

        found = discover_cameras(bag.topics, params)
        _say(f'cameras discovered in the bag: {", ".join(found) if found else "none"} '
             f'(namespaces with {params.image_topic} and {params.camera_info_topic})')
        if args.cameras:
            cameras, why = list(args.cameras), '--cameras'
        elif tuple(params.cameras) != Params().cameras:
            cameras, why = list(params.cameras), 'params file'
        else:
            cameras, why = found, 'discovered'
        # A damaged or empty bag that yields no (usable) camera is nothing processed, not a
        # usage error.
        unusable = EXIT_DAMAGED if bag.damage or not sum(bag.counts.values()) else EXIT_USAGE
        if not cameras:
            _warn('magp_replay: no cameras: none found in the bag and none given (--cameras '
                  'or cameras: in the params file)')
            for d in bag.damage:
                _warn(f'  damaged: {d}')
            return unusable, stats
        types = {_rel(t): mt for t, mt in bag.topics.items()}
        absent = [c for c in cameras if types.get(_rel(params.topic(c, 'image'))) != IMAGE]
        if absent:
            _warn(f'magp_replay: camera(s) {absent} have no {params.image_topic} topic of type '
                  f'{IMAGE} in the bag; cameras found: {found}')
            for d in bag.damage:
                _warn(f'  damaged: {d}')
            return unusable, stats
        try:
            params = _with_cameras(params, cameras)
        except ValueError as exc:
            _warn(f'magp_replay: {exc}')
            return EXIT_USAGE, stats
        inputs = _input_topics(params, bag.topics, warn=_warn)
        _say(f'cameras used ({why}): {", ".join(cameras)}')
        for cam in cameras:
            got = [k for t, (c, k) in inputs.items() if c == cam]
            pose = 'pose topic' if 'pose' in got else (
                'extrinsics' if params.cam_to_world(cam) is not None else 'predicted')
            _say(f'  {cam}: {", ".join(got)}; pose: {pose}')

        evaluator = None
        if args.eval:
            evaluator = Evaluator(bag, params)
            if not evaluator.usable:
                _warn(f'magp_replay: --eval: the bag has no ground truth for this '
                      f'({", ".join(evaluator.missing)}); metrics skipped')
                evaluator = None

        start_ns = bag.start_ns + int(round((args.start or 0.0) * NS))
        stop_ns = None if args.duration is None else start_ns + int(round(args.duration * NS))
        window = ((stop_ns or bag.end_ns) - start_ns) / max(1, bag.end_ns - bag.start_ns)
        first_images = bag.counts.get(next((t for t, (c, k) in inputs.items()
                                            if c == cameras[0] and k == 'image'), ''), 0)
        expected = int(round(first_images * min(1.0, max(0.0, window))))
        if args.max_sets:
            expected = min(expected, args.max_sets)

        try:
            out = BagOutput(args.output, overwrite=args.overwrite, compression=args.compression)
        except OutputExists as exc:
            _warn(f'magp_replay: {exc}')
            return EXIT_USAGE, stats
        except (OSError, ValueError) as exc:
            _warn(f'magp_replay: cannot write {args.output}: {exc}')
            return EXIT_USAGE, stats

        preview = Preview(expected // 2, params.world_frame) if args.preview else None
        problems = Counter()
        shown = set()

        def report(problem):
            key = (problem.topic, problem.category)
            problems[key] += 1
            if key not in shown:
                shown.add(key)
                _warn(f'  problem: {problem} (further ones counted)')

        skipped = Counter()
        decode_failures = Counter()
        timings = defaultdict(float)
        n_out = 0
        last_stamp = None
        period_ns = int(NS / params.max_rate) if params.max_rate > 0 else 0
        old_term = signal.signal(signal.SIGTERM, _on_sigterm)
        # Also when started with SIGINT ignored (a background job): an interrupt must still
        # remove the incomplete output.
        old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
        bar = None
        status = EXIT_OK
        jobs = args.jobs or workers.auto_jobs(params.device, expected)
        pool = None
        inflight = workers.InOrder(2 * jobs)
        last_submitted = None
        try:
            assembler = InputAssembler(params, report=report)
            try:
                if jobs > 1:
                    pool = workers.PipelinePool(params, jobs, _jazzy)
                    size = pool.wait_ready()
                    how = f'{jobs} worker processes, {pool.threads} model thread(s) each'
                else:
                    pipeline = Pipeline(make_reconstructor(params), params, out.ts)
                    size = pipeline.rec.input_size
                    how = '1 process'
            except (ValueError, OSError, RuntimeError, AssertionError) as exc:
                # weights missing or not ours, a device torch does not have (for CUDA when it
                # was built without, torch raises AssertionError): the user's to fix
                if isinstance(exc, workers.BrokenProcessPool):
                    raise
                out.abort()
                _warn(f'magp_replay: cannot load the model: {exc}')
                return EXIT_USAGE, stats
            stats['jobs'] = jobs
            _say(f'model: input {size[0]}x{size[1]}, device {params.device}, {how}; writing '
                 f'{out.path}')
            if sys.stderr.isatty() and not args.quiet:
                from tqdm import tqdm
                bar = tqdm(total=expected or None, unit='set', file=sys.stderr,
                           dynamic_ncols=True, leave=False)

            def finish(item, result, exc):
                nonlocal last_stamp, n_out
                s, log_ns = item
                if exc is not None:
                    if not isinstance(exc, SkippedSet):
                        raise exc
                    for p in exc.problems:
                        report(p)
                    skipped[', '.join(sorted({p.category for p in exc.problems})) or
                            'skipped'] += 1
                    return
                for p in result.problems:
                    report(p)
                t0 = time.perf_counter()
                if pool is not None:
                    for topic, msgtype, cdr in pool.wire(result):
                        out.write_raw('/' + topic.lstrip('/'), msgtype, cdr, s.stamp_ns)
                        n_out += 1
                    if evaluator is not None or preview is not None:
                        result = pool.messages(result)
                else:
                    for topic, msg in result:
                        out.write('/' + topic.lstrip('/'), msg, s.stamp_ns)
                        n_out += 1
                timings['write'] += time.perf_counter() - t0
                for k, v in result.timings.items():
                    timings[k] += v
                last_stamp = s.stamp_ns
                stats['sets_processed'] += 1
                if evaluator is not None:
                    evaluator.add_result(s, result, log_ns)
                if preview is not None:
                    preview.offer(stats['sets_processed'] - 1, s, result)
                if bar is not None:
                    bar.update(1)

            def drain():
                while inflight:
                    finish(*inflight.pop())

            def process(s, log_ns):
                """Run set `s` (with workers: start it; results are taken in order). False
                once --max-sets sets are done."""
                nonlocal last_submitted
                if pool is not None and args.max_sets:
                    # start no more sets than --max-sets could still use
                    while inflight and stats['sets_processed'] + len(inflight) >= args.max_sets:
                        finish(*inflight.pop())
                if args.max_sets and stats['sets_processed'] >= args.max_sets:
                    return False
                stats['sets_found'] += 1
                if period_ns and last_submitted is not None and \
                        s.stamp_ns - last_submitted < period_ns:
                    drain()       # max_rate counts from the last set processed, not skipped
                    if last_stamp is not None and s.stamp_ns - last_stamp < period_ns:
                        skipped['max_rate'] += 1
                        return True
                last_submitted = s.stamp_ns
                if pool is None:
                    try:
                        result, exc = pipeline.process(s), None
                    except SkippedSet as skip:
                        result, exc = None, skip
                    finish((s, log_ns), result, exc)
                    return True
                inflight.push((s, log_ns), pool.submit(s))
                while inflight.full():
                    finish(*inflight.pop())
                return True

            wanted = set(inputs)
            if evaluator is not None:
                wanted |= set(evaluator.topics)
            copy_all = args.include_inputs
            done = False
            t_read = time.perf_counter()
            for topic, msgtype, log_ns, raw in bag.messages(
                    None if copy_all else wanted, start_ns, stop_ns):
                if copy_all:
                    try:
                        out.write_raw(topic, msgtype, bag.to_cdr(raw, msgtype), log_ns,
                                      msgdef=None if msgtype in out.ts.types else
                                      bag.msgdef(msgtype))
                    except Exception as exc:  # noqa: BLE001 - undecodable: count, go on
                        decode_failures[topic] += 1
                        continue
                    if topic not in wanted:
                        continue
                try:
                    msg = bag.deserialize(raw, msgtype)
                    stamp = msg_adapters.stamp_to_ns(msg.header.stamp)
                except Exception:  # noqa: BLE001 - malformed message bytes
                    decode_failures[topic] += 1
                    continue
                if topic in inputs:
                    cam, kind = inputs[topic]
                    if pool is not None and bag.cdr_is_jazzy(msgtype):
                        pool.remember(msg, raw)
                    for s in assembler.add(cam, kind, stamp, msg):
                        if not process(s, log_ns):
                            done = True
                            break
                elif evaluator is not None:
                    evaluator.add_gt(topic, msg, log_ns)
                if done:
                    break
            if not done:
                for s in assembler.flush():
                    if not process(s, bag.end_ns):
                        break
            drain()
            if pool is not None:
                pool.close()          # every result is in: let the workers exit
                pool = None
            done = done or bool(args.max_sets and stats['sets_processed'] >= args.max_sets)
            if evaluator is not None and done:
                # Ground truth of the last sets may still follow in the bag.
                for topic, msgtype, log_ns, raw in bag.messages(
                        evaluator.topics, log_ns, log_ns + evaluator.GT_WAIT_NS):
                    try:
                        evaluator.add_gt(topic, bag.deserialize(raw, msgtype), log_ns)
                    except Exception:  # noqa: BLE001
                        decode_failures[topic] += 1
            wall_read = time.perf_counter() - t_read
            if bar is not None:
                bar.close()
                bar = None
            out.commit()
        except (KeyboardInterrupt, _Interrupted):
            if bar is not None:
                bar.close()
            out.abort()
            _warn(f'magp_replay: interrupted; removed the incomplete output {out.tmp}')
            return EXIT_INTERRUPTED, stats
        except workers.BrokenProcessPool:
            if bar is not None:
                bar.close()
            out.abort()
            cause = pool.death_cause() if pool is not None else ''
            how = (f'{cause}; ' if cause else '') + ('out of memory? ' if 'SIGKILL' in cause else '')
            _warn(f'magp_replay: a worker process died ({how}its error, if it had one, is above; '
                  f'--jobs 1 runs without workers); removed the incomplete output {out.tmp}')
            return EXIT_DAMAGED, stats
        except BaseException:
            if bar is not None:
                bar.close()
            out.abort()
            raise
        finally:
            if pool is not None:
                pool.close(cancel=True)
            signal.signal(signal.SIGTERM, old_term)
            signal.signal(signal.SIGINT, old_int)

        wall = time.perf_counter() - t_start
        stats.update(
            sets_skipped=sum(skipped.values()), skipped=dict(skipped),
            unmatched_images=int(getattr(assembler.sync, 'dropped', 0) or 0),
            decode_failures=dict(decode_failures), damage=list(bag.damage),
            problems={f'{t or "model"}: {c}': n for (t, c), n in problems.items()},
            wall_s=wall, loop_s=wall_read,
            sets_per_s=stats['sets_processed'] / wall_read if wall_read > 0 else 0.0,
            timings_s=dict(timings), output=str(out.path), output_messages=n_out,
            output_bytes=out.size())

        _say('')
        _say('summary')
        _say(f'  sets found       {stats["sets_found"]}')
        _say(f'  processed        {stats["sets_processed"]}')
        why = ', '.join(f'{n} {k}' for k, n in skipped.items())
        _say(f'  skipped          {stats["sets_skipped"]}' + (f' ({why})' if why else ''))
        if stats['unmatched_images']:
            _say(f'  images in no set {stats["unmatched_images"]} (no partner within slop '
                 f'{params.slop:g} s)')
        if decode_failures:
            _say(f'  undecodable      {sum(decode_failures.values())} messages ('
                 + ', '.join(f'{t}: {n}' for t, n in decode_failures.items()) + '), skipped')
        if problems:
            _say('  input problems   ' + '; '.join(f'{t or "model"} {c}: {n}'
                                                   for (t, c), n in problems.items()))
        busy = sum(timings.values())
        split = ', '.join(f'{k} {100 * v / busy:.0f}%' for k, v in timings.items()) if busy \
            else ''
        _say(f'  throughput       {stats["sets_per_s"]:.2f} sets/s' +
             (f' ({split})' if split else ''))
        _say(f'  wall time        {wall:.1f} s')
        _say(f'  output           {out.path} ({n_out} messages, '
             f'{stats["output_bytes"] / 1e6:.1f} MB)')

        if bag.damage:
            _warn('magp_replay: the input is damaged; everything readable was processed:')
            for d in bag.damage:
                _warn(f'  {d}')
            status = EXIT_DAMAGED
        if decode_failures:
            status = EXIT_DAMAGED
        if stats['sets_processed'] == 0:
            _warn('magp_replay: no set was processed')
            status = EXIT_DAMAGED

        if evaluator is not None:
            evaluator.finish()
            summary = evaluator.summary()
            summary.update(bag=str(bag.path), output=str(out.path), cameras=cameras,
                           weights=params.weights or 'shipped', device=params.device,
                           params=params.to_dict())
            stats['eval'] = summary
            _say('')
            _say(f'metrics ({summary["sets_evaluated"]} sets against the bag\'s ground truth; '
                 'per set over all views, mean over sets)')
            _say(metrics_markdown(summary))
            json_path = out.path.parent / (out.path.name + '.eval.json')
            _atomic_write(json_path, json.dumps(summary, indent=2, default=str) + '\n')
            _say(f'metrics written to {json_path}')
        if preview is not None:
            caption = ''
            if evaluator is not None and stats['eval']['depth']:
                m = stats['eval']['depth']
                caption = f'depth AbsRel {m["absrel"]:.3f}, delta<1.25 {m["d1.25"]:.3f}'
            if preview.write(args.preview, caption, bag.start_ns):
                _say(f'preview written to {args.preview}')
    return status, stats


# =============================================================================================
# Play
# =============================================================================================

def _is_ground_truth(topic):
    parts = _rel(topic).split('/')
    return 'gt' in parts


def play(args):
    """Publish the bag's topics with their original timing (scaled by --rate)."""
    import rclpy
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                           qos_profile_sensor_data)
    try:
        bag = BagInput(args.input)
    except InputError as exc:
        _warn(f'magp_replay: {exc}')
        return EXIT_DAMAGED
    with bag:
        if args.topics:
            wanted = {t for t in bag.topics if _rel(t) in {_rel(x) for x in args.topics}}
            missing = sorted({_rel(x) for x in args.topics} - {_rel(t) for t in wanted})
            if missing:
                _warn(f'magp_replay: not in the bag: {missing}')
                return EXIT_USAGE
        else:
            wanted = {t for t in bag.topics if not _is_ground_truth(t)}
        classes = {}
        for t in sorted(wanted):
            pkg, _, name = bag.topics[t].split('/')
            try:
                classes[t] = getattr(importlib.import_module(f'{pkg}.msg'), name)
            except (ImportError, AttributeError):
                _warn(f'magp_replay: no rclpy message type {bag.topics[t]} for {t}; not played')
        if not classes:
            _warn('magp_replay: nothing to play')
            return EXIT_USAGE
        rclpy.init(args=None)
        node = rclpy.create_node('magp_replay_player')
        latched = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        pubs = {t: node.create_publisher(c, '/' + _rel(t), latched if _rel(t) == 'tf_static'
                                         else qos_profile_sensor_data)
                for t, c in classes.items()}
        clock_pub = None
        if args.clock:
            from rosgraph_msgs.msg import Clock
            clock_pub = node.create_publisher(Clock, '/clock', 10)
        _say(f'playing {bag.path} at rate {args.rate:g}: ' + ', '.join(
            '/' + _rel(t) for t in sorted(pubs)) + (' (+ /clock)' if clock_pub else ''))
        rate = float(args.rate)
        published = 0
        if args.delay:
            time.sleep(args.delay)  # let subscribers discover the publishers first
        status = EXIT_OK
        try:
            while True:
                wall0 = time.monotonic()
                bag0 = bag.start_ns
                last_clock = 0.0
                for topic, msgtype, log_ns, raw in bag.messages(set(pubs)):
                    target = wall0 + (log_ns - bag0) / NS / rate
                    while True:
                        now = time.monotonic()
                        if clock_pub is not None and now - last_clock >= 0.01:
                            bag_now = bag0 + int(min(now - wall0, target - wall0) * rate * NS)
                            _publish_clock(clock_pub, bag_now)
                            last_clock = now
                        if now >= target:
                            break
                        time.sleep(min(target - now, 0.01))
                    if clock_pub is not None:
                        _publish_clock(clock_pub, log_ns)
                    try:
                        pubs[topic].publish(bytes(bag.to_cdr(raw, msgtype)))
                    except Exception as exc:  # noqa: BLE001 - one bad message never stops play
                        _warn(f'magp_replay: {topic}: not published: {exc}')
                        continue
                    published += 1
                if bag.damage:
                    status = EXIT_DAMAGED
                if not args.loop:
                    break
                _say(f'looping ({published} messages so far)')
        except KeyboardInterrupt:
            pass
        finally:
            _say(f'published {published} messages')
            node.destroy_node()
            rclpy.try_shutdown()
        for d in bag.damage:
            _warn(f'magp_replay: damaged input: {d}')
        return status


def _publish_clock(pub, ns):
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    pub.publish(Clock(clock=Time(sec=int(ns // NS), nanosec=int(ns % NS))))


# =============================================================================================
# Command line
# =============================================================================================

def build_parser():
    ap = argparse.ArgumentParser(
        prog='magp_replay',
        description='Run a recorded bag through the magp_node pipeline into a new bag, or '
                    'play it into a live ROS graph (--play).',
        epilog='Exit status: 0 done, 1 damaged input, nothing processed or a worker died, 2 bad '
               'arguments / refused / a model that does not load, 130 interrupted.')
    ap.add_argument('input', help='rosbag2 directory, .mcap, .db3 or ROS 1 .bag')
    ap.add_argument('-o', '--output', help='output rosbag2 directory (mcap)')
    ap.add_argument('--params-file', help='magp_node params file (default: INPUT.yaml next to '
                    'the bag if there is one, else the node defaults)')
    ap.add_argument('-p', '--param', action='append', metavar='NAME=VALUE',
                    help='override one parameter, e.g. -p device=cuda -p resolution=256')
    ap.add_argument('--cameras', nargs='+', metavar='NS', help='camera namespaces, in order')
    ap.add_argument('--start', type=float, default=0.0, metavar='SEC',
                    help='skip SEC seconds from the start of the bag')
    ap.add_argument('--duration', type=float, metavar='SEC', help='process SEC seconds')
    ap.add_argument('--max-sets', type=int, metavar='N', help='stop after N processed sets')
    ap.add_argument('--include-inputs', action='store_true',
                    help='copy every input topic into the output too')
    ap.add_argument('--eval', action='store_true',
                    help='score against <camera>/gt/depth and gt/poses; JSON next to OUTPUT')
    ap.add_argument('--preview', metavar='PNG', help='write a preview image of one set')
    ap.add_argument('--overwrite', action='store_true', help='replace an existing OUTPUT')
    ap.add_argument('--compression', choices=('zstd', 'none'), default='zstd',
                    help='mcap chunk compression of OUTPUT (default zstd, level 1: about 1.5x '
                         'smaller; none: faster to write)')
    ap.add_argument('-j', '--jobs', type=int, default=0, metavar='N',
                    help='worker processes running the model side by side (default 0: 2 on a '
                         'CPU with 2+ cores for bags of 150+ sets, else 1); num_threads is then '
                         'per worker (0: the cores but one, shared out)')
    ap.add_argument('-q', '--quiet', action='store_true', help='no progress bar')
    g = ap.add_argument_group('play')
    g.add_argument('--play', action='store_true', help='publish the bag instead')
    g.add_argument('--rate', type=float, default=1.0, help='playback speed factor')
    g.add_argument('--loop', action='store_true', help='start over at the end')
    g.add_argument('--clock', action='store_true', help='publish /clock (for use_sim_time)')
    g.add_argument('--delay', type=float, default=0.0, metavar='SEC',
                   help='wait SEC seconds after creating the publishers before playing')
    g.add_argument('--topics', nargs='+', metavar='TOPIC',
                   help='topics to play (default: all but ground truth)')
    return ap


def main(argv=None):
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.play:
        if not args.rate > 0 or args.delay < 0:
            ap.error('--rate must be > 0 and --delay >= 0')
        return play(args)
    if not args.output:
        ap.error('-o/--output is required (or --play)')
    if args.max_sets is not None and args.max_sets < 1:
        ap.error('--max-sets must be >= 1')
    if args.jobs < 0:
        ap.error('--jobs must be >= 0 (0: automatic)')
    if args.start < 0 or (args.duration is not None and args.duration <= 0):
        ap.error('--start must be >= 0 and --duration > 0')
    inp = pathlib.Path(args.input).resolve()
    outp = pathlib.Path(args.output).resolve()
    if outp == inp or inp in outp.parents or outp in inp.parents:
        ap.error(f'output {args.output} would overlap the input {args.input}')
    status, _ = replay(args)
    return status


if __name__ == '__main__':
    sys.exit(main())
