"""magp_node on compressed inputs, over DDS: the node runs as its own process with
``image_transport: compressed`` and ``depth_transport: compressedDepth`` (the wrist camera's
image overridden back to raw with ``image_transport.wrist``: a mixed rig), this process
publishes sensor_msgs/CompressedImage (jpeg), compressedDepth (16UC1 and 32FC1) and
CameraInfo, and records the outputs, the confidence images among them. Corrupt payloads are
logged once per topic and problem, and the node keeps publishing.
"""

import re
import signal

import numpy as np
import pytest

import msg_adapters as ma
from magp_ros.training.synth import sample_views
from test_node_rig import MS, Rig, start_node

CAMERAS = ['head', 'wrist']
W, H = 160, 120


@pytest.fixture(scope='module')
def scene():
    return sample_views(seed=7, n_views=2, width=W, height=H, kind='tabletop')


@pytest.fixture(scope='module')
def node(magp_executable, ros_env, tmp_path_factory, scene):
    proc = start_node(magp_executable('magp_node'), ros_env, tmp_path_factory.mktemp('node_compressed'),
                      CAMERAS, scene, '-p', 'image_transport.wrist:=raw',
                      extra_params='    image_transport: compressed\n    depth_transport: compressedDepth\n')
    yield proc
    proc.stop(signal.SIGKILL)


class CompressedRig(Rig):
    """The test rig publishing the transports the node expects: head's image as jpeg
    CompressedImage on image_raw/compressed, both depths as compressedDepth on
    depth/image_raw/compressedDepth (head 16UC1 mm, wrist 32FC1 m), wrist's image raw."""

    def __init__(self, cameras, scene):
        super().__init__(cameras, scene)
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CompressedImage, Image
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        for (cam, kind), pub in list(self.pubs.items()):
            if (cam, kind) in (('head', 'image'), ('head', 'depth'), ('wrist', 'depth')):
                self.node.destroy_publisher(pub)
                suffix = '/compressed' if kind == 'image' else '/compressedDepth'
                topic = f'/{cam}/' + ('image_raw' if kind == 'image' else 'depth/image_raw')
                self.pubs[cam, kind] = self.node.create_publisher(
                    CompressedImage, topic + suffix, qos)
        m = self.messages
        m['head', 'image'] = ma.numpy_to_compressed_image(
            scene['rgb'][0], 'rgb8', 'jpeg', quality=95, header=m['head', 'image'].header)
        for i, cam in enumerate(cameras):
            raw = m[cam, 'depth']
            m[cam, 'depth'] = ma.numpy_to_compressed_depth(
                np.array(ma.image_to_numpy(raw)), raw.encoding, header=raw.header)
        # record the confidence images too
        for cam in cameras:
            topic = f'/{cam}/magp/confidence'
            self.subs.append(self.node.create_subscription(Image, topic, self._recorder(topic),
                                                           qos))
            self.output_topics.append(topic)


@pytest.fixture(scope='module')
def rig(node, scene):
    r = CompressedRig(CAMERAS, scene)
    r.wait_connected(node)
    r.stream(1.0)   # warm up
    yield r
    r.close()


def by_stamp(rig, topic, stamps):
    return {st: msg for st, msg, _ in rig.outputs(topic) if st in set(stamps)}


def test_compressed_inputs_give_metric_depth(rig, node, scene):
    assert 'head/image_raw/compressed' in node.log()          # the ready line lists inputs
    stamps = rig.stream_until_outputs(2)
    for i, cam in enumerate(CAMERAS):
        own = [s + i * 2 * MS for s in stamps]
        depths = by_stamp(rig, f'/{cam}/magp/depth', own)
        assert depths, cam
        for d in depths.values():
            assert (d.header.frame_id, d.encoding, d.width, d.height) == (
                f'{cam}_optical', '32FC1', W, H)
            m = ma.depth_to_metres(d)
            # given depth through compressedDepth: 16UC1 exact to the mm, 32FC1 within its
            # quantisation (d^2 / 10100 m, under 2 mm here)
            assert np.nanmedian(np.abs(m - scene['depth'][i])) < 0.002, cam
    diag = rig.diagnostics[-1][3]
    assert diag['missing head'] == 'none' and diag['missing wrist'] == 'none'
    assert float(diag['input rate /head/image_raw/compressed (Hz)']) > 0
    assert float(diag['input rate /wrist/depth/image_raw/compressedDepth (Hz)']) > 0


def test_confidence_image_matches_depth(rig):
    stamps = rig.stream_until_outputs(2)
    for i, cam in enumerate(CAMERAS):
        own = [s + i * 2 * MS for s in stamps]
        depths = by_stamp(rig, f'/{cam}/magp/depth', own)
        confs = by_stamp(rig, f'/{cam}/magp/confidence', own)
        assert set(confs) == set(depths) and confs
        for st, c in confs.items():
            d = depths[st]
            assert (c.encoding, c.width, c.height) == ('32FC1', d.width, d.height)
            assert c.header.frame_id == d.header.frame_id
            assert ma.stamp_to_ns(c.header.stamp) == ma.stamp_to_ns(d.header.stamp) == st
            acc = ma.image_to_numpy(c)
            assert np.isfinite(acc).all() and acc.min() >= 0 and acc.max() <= 1
            # given depth: the model is sure of it (1 - 1/c near 1)
            assert np.median(acc) > 0.9


def corrupt_copy(msg, data):
    from sensor_msgs.msg import CompressedImage
    out = CompressedImage(header=msg.header, format=msg.format)
    out.data = data
    return out


def warnings_about(log, topic, words):
    return [line for line in log.splitlines() if f'{topic}: ' in line and words in line]


def test_corrupt_jpeg_is_logged_throttled_and_the_node_keeps_serving(rig, node):
    good = rig.messages['head', 'image']
    bad = corrupt_copy(good, b'\xff\xd8\xff\xe0' + bytes(200))
    sent = rig.stream(1.5, replace={('head', 'image'): bad})   # 15 corrupt frames in 1.5 s
    topic = '/head/image_raw/compressed'
    assert rig.wait_for(lambda: warnings_about(node.log(), topic, 'not a decodable jpeg'), 10), \
        node.log()
    rig.stream_until_outputs(2)                                 # it serves again
    assert node.alive()
    assert rig.stamps_out('/magp/points', sent) == []           # the corrupt sets: skipped
    lines = warnings_about(node.log(), topic, 'not a decodable jpeg')
    assert 'CompressedImage.data' in lines[0] and 'set skipped' in lines[0], lines
    # every one counted, one line per topic and problem every 5 s
    rig.stream(1.5)
    count = int(rig.diagnostics[-1][3][f'problems {topic} (image)'])
    assert count >= 5 and len(lines) <= 2, (count, lines)
    assert len(lines) == 1 or 'similar in the last 5 s' in lines[1], lines


def test_corrupt_compressed_depth_is_treated_as_missing(rig, node, scene):
    good = rig.messages['wrist', 'depth']
    data = bytes(good.data)
    bad = corrupt_copy(good, data[:12] + data[12:40])             # PNG cut short
    rig.stream(1.5, replace={('wrist', 'depth'): bad})
    topic = '/wrist/depth/image_raw/compressedDepth'
    assert rig.wait_for(lambda: warnings_about(node.log(), topic, 'depth treated as missing'),
                        10), node.log()
    lines = warnings_about(node.log(), topic, 'depth treated as missing')
    assert len(lines) <= 2 and re.search(r'not a decodable png', lines[0]), lines
    assert 'PNG input buffer is incomplete' not in node.log()   # no unthrottled OpenCV lines
    # still publishing for the wrist camera while its depth is bad, and metric again after
    stamps = rig.stream_until_outputs(2)
    own = [s + 2 * MS for s in stamps]
    d = ma.depth_to_metres(next(iter(by_stamp(rig, '/wrist/magp/depth', own).values())))
    assert np.nanmedian(np.abs(d - scene['depth'][1])) < 0.002
    assert node.alive()


def test_sigint_exits_cleanly(rig, node):
    code = node.stop(signal.SIGINT)
    log = node.log()
    assert code == 0, log
    assert 'Traceback' not in log, log
