"""Reading bags: rosbag2 (sqlite3, mcap) and ROS 1 bags opened read-only, and the cameras and
input topics a bag holds.
"""

import pathlib
from collections import Counter


NS = 1_000_000_000

class InputError(Exception):
    """The input bag cannot be opened at all."""


def _jazzy():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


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
            from magp_ros.replay.salvage import McapSalvage
            self._salvage = McapSalvage(mcap_file, self.damage)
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
            from magp_ros.replay.salvage import McapSalvage
            salvage = McapSalvage(mcap_file, self.damage, typestore=self.typestore)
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


# =============================================================================================
# Cameras and topics
# =============================================================================================

IMAGE = 'sensor_msgs/msg/Image'
COMPRESSED = 'sensor_msgs/msg/CompressedImage'
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
# Message types each input kind may have (what the pipeline can read); a topic of another type
# under an input's name is not used: its messages would reach the adapters as the wrong thing.
# Images and depth are Image on the raw transport's topic, CompressedImage on the compressed
# (compressedDepth) one: `input_msgtype` says which.
INPUT_MSGTYPES = {
    'image': (IMAGE, COMPRESSED), 'depth': (IMAGE, COMPRESSED), 'camera_info': (CAMERA_INFO,),
    'pose': ('geometry_msgs/msg/PoseStamped', 'geometry_msgs/msg/PoseWithCovarianceStamped',
             'geometry_msgs/msg/TransformStamped'),
}


def _rel(topic):
    return topic.lstrip('/')


def input_msgtype(params, camera, kind):
    """The message type of ``camera``'s ``kind`` input on its transport."""
    if kind in ('image', 'depth'):
        return IMAGE if params.transport(camera, kind) == 'raw' else COMPRESSED
    return INPUT_MSGTYPES[kind]


def discover_cameras(topics, params):
    """Namespaces with an image (an Image `image_topic`, or a CompressedImage on
    `image_topic`/compressed) and a CameraInfo `camera_info_topic`, sorted.

    ``topics``: bag topic -> msgtype. A namespace whose image topic is another camera's depth
    topic is not a camera of its own.
    """
    rel = {_rel(t): mt for t, mt in topics.items()}
    image, info = params.image_topic.strip('/'), params.camera_info_topic.strip('/')
    found = []
    for t, mt in rel.items():
        if mt == COMPRESSED and t.endswith('/compressed'):
            t = t[:-len('/compressed')]
        elif mt != IMAGE:
            continue
        if not (t == image or t.endswith('/' + image)):
            continue
        ns = t[:-len(image)].rstrip('/')
        if not ns:
            continue
        if rel.get(f'{ns}/{info}') == CAMERA_INFO and ns not in found:
            found.append(ns)
    depth = params.depth_topic.strip('/')
    depth_topics = {f'{ns}/{depth}' for ns in found}
    return sorted(ns for ns in found if f'{ns}/{image}' not in depth_topics)


def choose_transports(params, topics):
    """``params`` with each camera's image and depth transport set to what the bag holds:
    the configured transport's topic when it is there with the right type, else the other
    transport's (a bag of compressed images read with the default raw). Returns (params,
    notes), one note per camera input switched."""
    from magp_ros.params import TRANSPORTS
    rel = {_rel(t): mt for t, mt in topics.items()}
    switch, notes = {}, []
    for cam in params.cameras:
        for kind in ('image', 'depth'):
            if kind == 'depth' and not params.use_depth:
                continue
            if rel.get(_rel(params.topic(cam, kind))) == input_msgtype(params, cam, kind):
                continue
            for other in TRANSPORTS[kind]:
                if other == params.transport(cam, kind):
                    continue
                trial = params.with_transports({(cam, kind): other})
                if rel.get(_rel(trial.topic(cam, kind))) == input_msgtype(trial, cam, kind):
                    switch[cam, kind] = other
                    notes.append(f'{cam} {kind}: {params.topic(cam, kind)} is not in the bag, '
                                 f'{trial.topic(cam, kind)} is: reading it ({other})')
                    break
    return (params.with_transports(switch) if switch else params), notes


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
            expected = input_msgtype(params, cam, kind)
            expected = (expected,) if isinstance(expected, str) else expected
            if topics[bag_topic] not in expected:
                if warn is not None:
                    warn(f'magp_replay: {bag_topic} is {topics[bag_topic]}, expected '
                         f'{" or ".join(expected)} for {cam} {kind}; not used')
                continue
            out[bag_topic] = (cam, kind)
    return out
