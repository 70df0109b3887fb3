"""magp_replay on damaged and odd bags: random truncation and byte corruption (hypothesis), empty
bags, unreadable metadata, unknown message types, inputs of the wrong type, missing camera
infos, a truncated sqlite3 bag.

The guarantees checked: the replay never dies with a traceback; it processes every set that is
still readable (for a cut file, every set whose chunks lie before the cut); it reports the
damage and exits 1 when the input was damaged; an output under the final name is always a
complete, readable bag, and no ``.incomplete`` folder is left behind.

Test bags are written here (two 32x24 cameras, six frames, small CRC-checked mcap chunks), runs
go through ``magp_ros.replay.main`` in-process as in test_replay.py.
"""

import collections
import contextlib
import io
import os
import pathlib
import re
import shutil
import tempfile

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings, strategies as st

import msg_adapters as ma
from magp_ros import replay

torch.set_num_threads(1)
EXAMPLES = int(os.environ.get('MAGP_FUZZ_EXAMPLES', '200'))
# A replay run loads the model and processes a few sets: a tenth of the adapters' count.
FUZZ = settings(max_examples=max(1, EXAMPLES // 10), derandomize=True, database=None,
                deadline=None, print_blob=False,
                suppress_health_check=[HealthCheck.too_slow])
CASES = collections.defaultdict(collections.Counter)

TS = replay.bag_input._jazzy()
CAMS = ('left', 'right')
W, H, FRAMES = 32, 24, 6
T0 = 1_700_000_000 * 10**9
FAST = ['-q', '-p', 'num_threads=1', '-p', 'resolution=32']
CHUNK_SIZE = 3000  # about one image per chunk: a cut loses only what lies after it


def frame_ns(k, i):
    return T0 + k * 100_000_000 + i * 2_000_000


def messages(with_info=True, image_type='sensor_msgs/msg/Image', extra=()):
    """(log_ns, topic, msgtype, cdr bytes) of the test bag, in receive order."""
    from magp_ros.training.synth import sample_views
    s = sample_views(seed=5, n_views=2, width=W, height=H, kind='tabletop')
    out = []
    for k in range(FRAMES):
        for i, cam in enumerate(CAMS):
            ns = frame_ns(k, i)
            hdr = ma.make_header(ns, f'{cam}_optical', TS)
            if with_info:
                info = ma.intrinsics_to_camera_info(s['K'][i], W, H, header=hdr, cls=TS)
                out.append((ns + 500_000, f'/{cam}/camera_info', info.__msgtype__,
                            TS.serialize_cdr(info, info.__msgtype__)))
            if image_type == 'sensor_msgs/msg/Image':
                img = ma.numpy_to_image(s['rgb'][i], 'rgb8', header=hdr, cls=TS)
            else:  # e.g. a compressed image recorded under the raw image's name
                img = TS.types[image_type](header=hdr, format='png',
                                           data=np.arange(64, dtype=np.uint8))
            out.append((ns + 1_000_000, f'/{cam}/image_raw', image_type,
                        TS.serialize_cdr(img, image_type)))
        for topic, msgtype, cdr in extra:
            out.append((frame_ns(k, 0) + 3_000_000, topic, msgtype, cdr))
    return sorted(out, key=lambda m: m[0])


def write_mcap(path, msgs, msgdefs=None):
    """A bare .mcap file (the replay reads those as well as rosbag2 folders)."""
    from mcap.writer import CompressionType, Writer
    msgdefs = dict(msgdefs or {})
    with open(path, 'wb') as f:
        w = Writer(f, chunk_size=CHUNK_SIZE, compression=CompressionType.NONE)
        w.start(profile='ros2', library='test_fuzz_replay')
        schemas, channels = {}, {}
        for log_ns, topic, msgtype, cdr in msgs:
            if msgtype not in schemas:
                text = msgdefs.get(msgtype) or TS.generate_msgdef(msgtype, ros_version=2)[0]
                schemas[msgtype] = w.register_schema(name=msgtype, encoding='ros2msg',
                                                     data=text.encode())
            if topic not in channels:
                channels[topic] = w.register_channel(topic=topic, message_encoding='cdr',
                                                     schema_id=schemas[msgtype])
            w.add_message(channel_id=channels[topic], log_time=log_ns, publish_time=log_ns,
                          data=bytes(cdr))
        w.finish()
    return path


_clean = {}


def clean_bag():
    """(bytes of the intact test bag, its chunk layout, the stamps a clean run outputs)."""
    if not _clean:
        with tempfile.TemporaryDirectory() as tmp:
            path = write_mcap(pathlib.Path(tmp) / 'bag.mcap', messages())
            data = path.read_bytes()
            status, out, err = run(path, '-o', pathlib.Path(tmp) / 'out')
            assert status == 0, err
            stamps = output_stamps(pathlib.Path(tmp) / 'out')
        assert len(stamps) == FRAMES
        _clean.update(data=data, chunks=chunk_layout(data), stamps=stamps)
    return _clean['data'], _clean['chunks'], _clean['stamps']


def chunk_layout(data):
    """[(end offset of the chunk, [(topic, log_ns) of its messages])] in file order."""
    from mcap.records import Channel, Chunk
    from mcap.stream_reader import StreamReader, breakup_chunk
    f = io.BytesIO(data)
    out, topics = [], {}
    for rec in StreamReader(f, emit_chunks=True).records:
        if isinstance(rec, Chunk):
            msgs = []
            for r in breakup_chunk(rec):
                if isinstance(r, Channel):
                    topics[r.id] = r.topic
                elif hasattr(r, 'log_time'):
                    msgs.append((topics[r.channel_id], r.log_time))
            out.append((f.tell(), msgs))
    return out


def readable_frames(chunks, cut):
    """Frames whose images (and everything before them in the file) lie before ``cut``."""
    images = [m for end, msgs in chunks if end <= cut for m in msgs if m[0].endswith('image_raw')]
    k = 0
    while all((f'/{cam}/image_raw', frame_ns(k, i) + 1_000_000) in images
              for i, cam in enumerate(CAMS)) and k < FRAMES:
        k += 1
    return k


def run(*args):
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        status = replay.main([str(a) for a in args] + FAST)
    return status, stdout.getvalue(), stderr.getvalue()


def read_bag(path):
    from rosbags.highlevel import AnyReader
    out = collections.defaultdict(list)
    with AnyReader([pathlib.Path(path)]) as r:
        for c, t, raw in r.messages():
            out[c.topic].append(r.deserialize(raw, c.msgtype))
    return out


def output_stamps(path):
    return sorted(ma.stamp_to_ns(m.header.stamp) for m in read_bag(path)['/magp/points'])


def check_outcome(tmp, status, stdout, stderr, src_name):
    """What holds for every run, damaged or not; returns the output's set stamps."""
    assert status in (replay.EXIT_OK, replay.EXIT_DAMAGED), (status, stderr)
    assert 'Traceback' not in stderr
    left = sorted(p.name for p in tmp.iterdir())
    assert set(left) <= {src_name, 'out'}, left  # nothing .incomplete, nothing else
    if not (tmp / 'out').exists():
        assert status == replay.EXIT_DAMAGED
        return []
    stamps = output_stamps(tmp / 'out')  # the whole bag reads back
    processed = int(re.search(r'processed +(\d+)', stdout).group(1))
    assert len(stamps) == processed
    if status == replay.EXIT_DAMAGED:
        assert 'damaged' in stderr or 'undecodable' in stdout or 'no set' in stderr, stderr
    return stamps


# ---- random damage -----------------------------------------------------------------------------

@st.composite
def damage(draw):
    data, _, _ = clean_bag()
    n = len(data)
    kind = draw(st.sampled_from(['truncate', 'truncate', 'flip', 'zero']))
    if kind == 'truncate':
        return kind, draw(st.integers(0, n - 1))
    if kind == 'flip':
        return kind, sorted(draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=8)))
    start = draw(st.integers(0, n - 1))
    return kind, (start, min(n, start + draw(st.integers(1, 4096))))


@FUZZ
@given(damage())
def prop_damaged_bag(case):
    data, chunks, clean_stamps = clean_bag()
    kind, where = case
    if kind == 'truncate':
        broken = data[:where]
    elif kind == 'flip':
        b = bytearray(data)
        for i in where:
            b[i] ^= 0xFF
        broken = bytes(b)
    else:
        broken = data[:where[0]] + bytes(where[1] - where[0]) + data[where[1]:]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        (tmp / 'bag.mcap').write_bytes(broken)
        status, stdout, stderr = run(tmp / 'bag.mcap', '-o', tmp / 'out')
        stamps = check_outcome(tmp, status, stdout, stderr, 'bag.mcap')
    assert set(stamps) <= set(clean_stamps)  # nothing invented from damaged bytes
    if kind == 'truncate':
        assert status == replay.EXIT_DAMAGED and 'damaged' in stderr, stderr
        readable = readable_frames(chunks, where)
        assert len(stamps) >= readable - 1, (where, readable, stamps, stdout, stderr)
    elif broken != data and status == replay.EXIT_OK and len(stamps) < len(clean_stamps):
        # undetectable damage (e.g. in the index) lost sets: the summary must say why
        assert re.search(r'input problems|images in no set|skipped +[1-9]', stdout), stdout
    CASES['damaged_bag'][f'{kind}: exit {status}'] += 1


def test_damaged_bags():
    CASES.pop('damaged_bag', None)
    clean_bag()
    prop_damaged_bag()
    got = CASES['damaged_bag']
    assert sum(got.values()) >= FUZZ.max_examples and got['truncate: exit 1'] >= 1, dict(got)


# ---- deterministic cases -----------------------------------------------------------------------

def make_input(tmp, kind):
    """Path of an empty or unusable input of the given kind."""
    if kind == 'zero_bytes':
        p = tmp / 'empty.mcap'
        p.write_bytes(b'')
    elif kind == 'garbage':
        p = tmp / 'noise.mcap'
        p.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    elif kind == 'no_messages':
        p = write_mcap(tmp / 'nothing.mcap', [])
    elif kind == 'empty_dir':
        p = tmp / 'bagdir'
        p.mkdir()
    elif kind == 'metadata_only':
        p = tmp / 'bagdir'
        p.mkdir()
        (p / 'metadata.yaml').write_text('rosbag2_bagfile_information:\n  version: 8\n')
    elif kind == 'db3_zero_bytes':
        p = tmp / 'empty.db3'
        p.write_bytes(b'')
    else:
        raise AssertionError(kind)
    return p


@pytest.mark.parametrize('kind', ['zero_bytes', 'garbage', 'no_messages', 'empty_dir',
                                  'metadata_only', 'db3_zero_bytes'])
def test_empty_and_unreadable_inputs(tmp_path, kind):
    src = make_input(tmp_path, kind)
    status, stdout, stderr = run(src, '-o', tmp_path / 'out')
    assert status == replay.EXIT_DAMAGED, (status, stderr)
    assert 'Traceback' not in stderr and stderr.strip()
    assert not (tmp_path / 'out.incomplete').exists()
    if (tmp_path / 'out').exists():  # an empty, complete bag
        assert not read_bag(tmp_path / 'out')['/magp/points']


def test_unreadable_metadata_falls_back_to_the_mcap(tmp_path):
    bag = tmp_path / 'bag'
    bag.mkdir()
    write_mcap(bag / 'bag.mcap', messages())
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed\n')
    status, stdout, stderr = run(bag, '-o', tmp_path / 'out')
    assert status == replay.EXIT_DAMAGED and 'damaged' in stderr, stderr
    assert len(output_stamps(tmp_path / 'out')) == FRAMES


BLOB = ('acme_msgs/msg/Blob', 'std_msgs/Header header\nuint8[] payload\nstring note\n')


def test_unknown_message_types_are_carried_not_fatal(tmp_path):
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg
    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg(BLOB[1], BLOB[0]))
    blob = ts.types[BLOB[0]](header=ma.make_header(T0, 'x', ts),
                             payload=np.arange(5, dtype=np.uint8), note='not ours')
    extra = [('/acme/blob', BLOB[0], ts.serialize_cdr(blob, BLOB[0]))]
    src = write_mcap(tmp_path / 'bag.mcap', messages(extra=extra),
                     msgdefs={BLOB[0]: ts.generate_msgdef(BLOB[0], ros_version=2)[0]})
    status, stdout, stderr = run(src, '-o', tmp_path / 'out', '--include-inputs')
    assert status == replay.EXIT_OK, stderr
    out = read_bag(tmp_path / 'out')  # AnyReader reads the type from the copied definition
    assert len(out['/magp/points']) == FRAMES and len(out['/acme/blob']) == FRAMES
    assert out['/acme/blob'][0].note == 'not ours'


def test_input_topic_of_the_wrong_type_is_not_used(tmp_path):
    # Before: the CompressedImage reached the adapters and the replay died (AttributeError).
    src = write_mcap(tmp_path / 'bag.mcap', messages(image_type='sensor_msgs/msg/CompressedImage'))
    status, stdout, stderr = run(src, '-o', tmp_path / 'out', '--cameras', 'left', 'right')
    assert status == replay.EXIT_USAGE, stderr
    assert "camera(s) ['left', 'right'] have no image_raw topic of type sensor_msgs/msg/Image" in stderr
    assert not (tmp_path / 'out').exists() and 'Traceback' not in stderr
    # An auxiliary input of the wrong type is skipped with a warning; the rest is used.
    msgs = [(t, topic.replace('/camera_info', '/depth/image_raw') if topic == '/left/camera_info'
             else topic, mt, cdr) for t, topic, mt, cdr in messages()]
    src = write_mcap(tmp_path / 'bag2.mcap', msgs)
    status, stdout, stderr = run(src, '-o', tmp_path / 'out2', '--cameras', 'left', 'right')
    assert status == replay.EXIT_OK, stderr
    assert ('/left/depth/image_raw is sensor_msgs/msg/CameraInfo, expected sensor_msgs/msg/Image '
            'for left depth; not used') in stderr
    assert len(output_stamps(tmp_path / 'out2')) == FRAMES


def test_missing_camera_infos(tmp_path):
    src = write_mcap(tmp_path / 'bag.mcap', messages(with_info=False))
    # Not discovered as cameras (a camera is an image + camera info pair) ...
    status, _, stderr = run(src, '-o', tmp_path / 'out')
    assert status == replay.EXIT_USAGE and 'no cameras' in stderr
    assert not (tmp_path / 'out').exists()
    # ... but named, they are processed with predicted intrinsics, and the summary says so.
    status, stdout, stderr = run(src, '-o', tmp_path / 'out', '--cameras', 'left', 'right')
    assert status == replay.EXIT_OK, stderr
    assert '  left: image; pose: predicted' in stdout
    out = read_bag(tmp_path / 'out')
    assert len(out['/magp/points']) == FRAMES
    K = np.asarray(out['/left/magp/camera_info'][0].k).reshape(3, 3)
    assert np.isfinite(K).all() and K[0, 0] > 0


def test_truncated_sqlite3_bag(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    bag = tmp_path / 'sq'
    with Writer(bag, version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns = {}
        for log_ns, topic, msgtype, cdr in messages():
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=TS)
            w.write(conns[topic], log_ns, cdr)
    db = next(bag.glob('*.db3'))
    data = db.read_bytes()
    db.write_bytes(data[:len(data) // 2])
    status, stdout, stderr = run(bag, '-o', tmp_path / 'out')
    check_outcome(tmp_path, status, stdout, stderr, 'sq')
    assert status == replay.EXIT_DAMAGED, (stdout, stderr)
