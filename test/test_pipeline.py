"""InputAssembler and Pipeline without a ROS graph: synchronisation of camera inputs, decoding,
the model call and the output messages, for rclpy and rosbags message classes alike.

The model here has random weights (`Reconstructor(weights='random')`): these tests are about
the plumbing, so they check only what holds for any weights (given depth, intrinsics and poses
come back exactly; frames, stamps, sizes). Accuracy of the shipped model is tested in
test_node.py and by the model's own tests.
"""

import cv2
import numpy as np
import pytest

import msg_adapters as ma
from magp_ros.params import Params
from magp_ros.assembler import InputAssembler, SetQueue, SkippedSet
from magp_ros.pipeline import Pipeline, output_topics
from magp_ros.training.synth import sample_views

W, H = 160, 120
MS = 1_000_000
T0 = 1_700_000_000 * 1_000_000_000


def pose7(T):
    q = ma.rotation_to_quaternion(T[:3, :3])
    return [float(v) for v in T[:3, 3]] + [float(v) for v in q]


@pytest.fixture(scope='module')
def scene():
    return sample_views(seed=11, n_views=2, width=W, height=H, kind='tabletop')


@pytest.fixture(scope='module')
def params(scene):
    return Params.from_dict({
        'cameras': ['left', 'right'], 'cloud_stride': 1,
        'extrinsics.left': pose7(scene['cam_to_world'][0]),
        'extrinsics.right': pose7(scene['cam_to_world'][1]),
    })


@pytest.fixture(scope='module')
def rec():
    import torch
    torch.set_num_threads(1)
    from magp_ros.engine.reconstructor import Reconstructor
    return Reconstructor(weights='random')


def header(stamp, frame, cls=None):
    return ma.make_header(stamp, frame, cls)


def image(scene, i, stamp, cls=None):
    return ma.numpy_to_image(scene['rgb'][i], 'rgb8', header(stamp, f'cam{i}_optical', cls),
                             cls=cls)


def info(scene, i, stamp, cls=None, K=None, size=(W, H)):
    return ma.intrinsics_to_camera_info(scene['K'][i] if K is None else K, size[0], size[1],
                                        header=header(stamp, f'cam{i}_optical', cls), cls=cls)


def depth_mm(scene, i, stamp, cls=None):
    mm = np.round(scene['depth'][i] * 1000).astype(np.uint16)
    return ma.numpy_to_image(mm, '16UC1', header(stamp, f'cam{i}_optical', cls), cls=cls)


def depth_m(d, i, stamp, cls=None):
    return ma.numpy_to_image(d.astype(np.float32), '32FC1', header(stamp, f'cam{i}_optical', cls),
                             cls=cls)


def feed(asm, msgs):
    sets = []
    for cam, kind, stamp, msg in msgs:
        sets += asm.add(cam, kind, stamp, msg)
    return sets


def frames(scene, n, depth=('left', 'right'), info_for=('left', 'right'), period=100 * MS,
           jitter=2 * MS, start=T0, cls=None):
    """Messages of n frames in arrival order; 'right' is `jitter` later than 'left'."""
    out = []
    for k in range(n):
        for i, cam in enumerate(('left', 'right')):
            st = start + k * period + i * jitter
            out.append((cam, 'image', st, image(scene, i, st, cls)))
            if cam in info_for:
                out.append((cam, 'camera_info', st, info(scene, i, st, cls)))
            if cam in depth:
                out.append((cam, 'depth', st, depth_mm(scene, i, st, cls)))
    return out


# -- InputAssembler -----------------------------------------------------------------------------

def test_sets_in_time_order_with_nearest_inputs(scene, params):
    asm = InputAssembler(params)
    sets = feed(asm, frames(scene, 5)) + asm.flush()
    # Live, the 5th set waits for a next frame to prove it best; flush (end of bag) emits it.
    assert [s.stamp_ns for s in sets] == [T0 + k * 100 * MS for k in range(5)]
    for s in sets:
        assert [c.name for c in s.cameras] == ['left', 'right']
        left, right = s.cameras
        assert right.stamp_ns - left.stamp_ns == 2 * MS
        for c in s.cameras:
            assert ma.stamp_to_ns(c.depth.header.stamp) == c.stamp_ns
            assert ma.stamp_to_ns(c.camera_info.header.stamp) == c.stamp_ns
            assert c.pose_source == 'extrinsics'
        np.testing.assert_allclose(left.cam_to_world, scene['cam_to_world'][0], atol=1e-9)
    assert asm.problems == []


def test_camera_without_depth_is_not_waited_for(scene, params):
    asm = InputAssembler(params)
    # 0.5 s apart: past the first second, nothing waits for right's depth and camera info
    sets = feed(asm, frames(scene, 5, depth=('left',), info_for=('left',), period=500 * MS))
    assert [s.stamp_ns for s in sets] == [T0 + k * 500 * MS for k in range(4)]
    for s in sets:
        assert s.cameras[0].depth is not None and s.cameras[0].camera_info is not None
        assert s.cameras[1].depth is None and s.cameras[1].camera_info is None
    # in the first second a set waits for the next one to complete (right's streams might
    # still start); the set at 1.0 s is out the moment it is complete, with the one before
    asm = InputAssembler(params)
    msgs = frames(scene, 4, depth=('left',), info_for=('left',), period=500 * MS)
    got = []
    for k, m in enumerate(msgs):
        got += [(s.stamp_ns, k) for s in asm.add(*m)]
    assert [st for st, _ in got] == [T0, T0 + 500 * MS, T0 + 1000 * MS]
    assert got[0][1] < got[1][1] == got[2][1]


def test_first_sets_wait_for_a_depth_stream_that_starts_late(scene, params):
    # A driver whose depth starts after its colour: at start nothing says right has depth,
    # yet its first depth image arrives after the first set is complete.
    asm = InputAssembler(params)
    msgs = [m for m in frames(scene, 3) if not (m[0] == 'right' and m[1] == 'depth')]
    assert len(msgs) == 15        # per frame: left image, info, depth; right image, info
    assert feed(asm, msgs[:10]) == [] and asm.held   # frame 1 proved frame 0's set complete
    late = T0 + 2 * MS
    sets = feed(asm, [('right', 'depth', late, depth_mm(scene, 1, late))])
    assert [s.stamp_ns for s in sets] == [T0]
    assert sets[0].cameras[1].depth is not None and sets[0].cameras[0].depth is not None


def test_set_waits_for_late_depth_then_next_set_releases_it(scene, params):
    asm = InputAssembler(params)
    # Frame 0 with depth, so depth is live for both cameras.
    feed(asm, frames(scene, 1))
    f1 = T0 + 100 * MS
    msgs = [('left', 'image', f1, image(scene, 0, f1)),
            ('left', 'camera_info', f1, info(scene, 0, f1)),
            ('right', 'image', f1 + 2 * MS, image(scene, 1, f1 + 2 * MS)),
            ('right', 'camera_info', f1 + 2 * MS, info(scene, 1, f1 + 2 * MS))]
    sets = feed(asm, msgs)
    assert [s.stamp_ns for s in sets] == [T0]  # frame 0 out when frame 1 proves it
    f2 = T0 + 200 * MS
    sets = feed(asm, [('left', 'image', f2, image(scene, 0, f2))])
    assert sets == [] and asm.held  # frame 1 complete, its depth not yet here
    sets = feed(asm, [('left', 'depth', f1, depth_mm(scene, 0, f1))])
    assert sets == [] and asm.held  # right's depth still missing
    sets = feed(asm, [('right', 'depth', f1 + 2 * MS, depth_mm(scene, 1, f1 + 2 * MS))])
    assert [s.stamp_ns for s in sets] == [f1]
    assert all(c.depth is not None for c in sets[0].cameras)
    # Frame 2's depth never comes: frame 3 completing releases frame 2 without it.
    f3 = T0 + 300 * MS
    sets = feed(asm, [('right', 'image', f2 + 2 * MS, image(scene, 1, f2 + 2 * MS)),
                      ('left', 'image', f3, image(scene, 0, f3)),
                      ('right', 'image', f3 + 2 * MS, image(scene, 1, f3 + 2 * MS)),
                      ('left', 'image', f3 + 100 * MS, image(scene, 0, f3 + 100 * MS))])
    assert [s.stamp_ns for s in sets] == [f2]
    assert all(c.depth is None for c in sets[0].cameras)


def test_time_jump_back_resets_and_out_of_order_is_dropped(scene, params):
    asm = InputAssembler(params)
    feed(asm, frames(scene, 3))
    late = T0 + 150 * MS
    assert feed(asm, [('left', 'image', late, image(scene, 0, late))]) == []
    assert [p.category for p in asm.problems] == ['stamp_back']
    assert asm.problems[0].topic == 'left/image_raw'
    back = T0 - 60 * 1_000_000_000  # bag loop: a minute earlier
    sets = feed(asm, frames(scene, 3, start=back))
    assert asm.resets == 1
    assert [p.category for p in asm.problems] == ['stamp_back', 'time_jump']
    # the last set before the jump is not lost: the jump ends that stream, like a bag's end
    assert [s.stamp_ns for s in sets] == [T0 + 200 * MS, back, back + 100 * MS]


def test_set_queue_keeps_order_bounds_and_counts_every_set():
    # depth 2 (the node's default): one slow set on a model that keeps up loses nothing
    q = SetQueue(2)
    assert q.put('a') == 0 and q.put('b') == 0
    assert q.take() == ('a', 0)
    assert q.put('c') == 0
    assert [q.take(), q.take()] == [('b', 0), ('c', 0)] and len(q) == 0
    # a model that cannot keep up: the oldest waiting set goes, the queue stays bounded
    dropped = sum(q.put(x) for x in 'defgh')
    assert (dropped, len(q)) == (3, 2) and q.take() == ('g', 0)
    # under a rate cap the newest goes next and the older ones count as dropped
    q.put('i')
    assert q.take(newest=True) == ('i', 1) and len(q) == 0
    # depth 1: only the newest waits
    q1 = SetQueue(1)
    assert [q1.put(x) for x in 'xyz'] == [0, 1, 1] and q1.take() == ('z', 0)
    with pytest.raises(IndexError):
        q1.take()
    with pytest.raises(ValueError, match='depth'):
        SetQueue(0)


def test_pose_topic_overrides_extrinsics_and_bad_frame_falls_back(scene):
    from geometry_msgs.msg import PoseStamped
    p = Params.from_dict({'cameras': ['left', 'right'], 'pose_topic': 'pose',
                          'extrinsics.right': pose7(scene['cam_to_world'][1])})
    asm = InputAssembler(p)
    T = scene['cam_to_world'][0].copy()
    T[:3, 3] += (0.1, 0.0, 0.0)
    msgs = []
    for k in range(3):
        st = T0 + k * 100 * MS
        msgs.append(('left', 'pose', st, ma.matrix_to_pose(T, cls=PoseStamped,
                                                            header=header(st, 'world'))))
        msgs.append(('right', 'pose', st, ma.matrix_to_pose(T, cls=PoseStamped,
                                                             header=header(st, 'odom'))))
        msgs += frames(scene, 1, start=st)
    sets = feed(asm, msgs) + asm.flush()
    assert sets
    for s in sets:
        left, right = s.cameras
        assert left.pose_source == 'topic'
        np.testing.assert_allclose(left.cam_to_world, T, atol=1e-9)
        assert right.pose_source == 'extrinsics'  # 'odom' is not world_frame
        np.testing.assert_allclose(right.cam_to_world, scene['cam_to_world'][1], atol=1e-9)
    assert {(q.topic, q.category) for q in asm.problems} == {('right/pose', 'frame')}


# -- Pipeline -----------------------------------------------------------------------------------

def one_set(scene, params, cls=None, **kw):
    asm = InputAssembler(params)
    sets = feed(asm, frames(scene, 2, cls=cls, **kw))
    assert sets
    return sets[0]


def cloud_xyz(msg):
    a = ma.pointcloud2_to_numpy(msg)
    return np.stack([a['x'], a['y'], a['z']], -1).astype(np.float64), a


def surface_error(points, scene):
    """Per point: |depth along the ray - true depth| in the view where it is nearest (m)."""
    best = np.full(len(points), np.inf)
    for K, T, d in zip(scene['K'], scene['cam_to_world'], scene['depth']):
        Tw = np.linalg.inv(T)
        pc = points @ Tw[:3, :3].T + Tw[:3, 3]
        z = pc[:, 2]
        with np.errstate(divide='ignore', invalid='ignore'):
            u = np.round(K[0, 0] * pc[:, 0] / z + K[0, 2])
            v = np.round(K[1, 1] * pc[:, 1] / z + K[1, 2])
        ok = (z > 0) & (u >= 0) & (u < d.shape[1]) & (v >= 0) & (v < d.shape[0])
        err = np.full(len(points), np.inf)
        err[ok] = np.abs(z[ok] - d[v[ok].astype(int), u[ok].astype(int)])
        best = np.minimum(best, err)
    return best


@pytest.mark.parametrize('family', ['rclpy', 'rosbags'])
def test_outputs_topics_stamps_frames_and_given_geometry(scene, params, rec, family):
    if family == 'rclpy':
        cls = None
    else:
        from rosbags.typesys import Stores, get_typestore
        cls = get_typestore(Stores.ROS2_JAZZY)
    s = one_set(scene, params, cls=cls)
    result = Pipeline(rec, params, classes=cls).process(s)
    topics = [t for t, _ in result]
    assert topics == list(output_topics(params))
    assert ma.family(result[0][1]) == family
    out = dict(result)
    for t in ('magp/points', 'magp/poses', 'magp/tokens'):
        assert ma.stamp_to_ns(out[t].header.stamp) == s.stamp_ns
        assert out[t].header.frame_id == 'world'
    for i, cam in enumerate(('left', 'right')):
        for kind in ('depth', 'camera_info'):
            msg = out[f'{cam}/magp/{kind}']
            assert ma.stamp_to_ns(msg.header.stamp) == s.cameras[i].stamp_ns
            assert msg.header.frame_id == f'cam{i}_optical'
        d = out[f'{cam}/magp/depth']
        assert (d.encoding, d.width, d.height) == ('32FC1', W, H)
        # Given (mm) depth comes back as given: metric to the millimetre.
        err = np.abs(ma.depth_to_metres(d) - scene['depth'][i])
        assert np.nanmax(err) <= 0.0006
        K, w, h, _, _ = ma.camera_info_to_intrinsics(out[f'{cam}/magp/camera_info'])
        np.testing.assert_allclose(K, scene['K'][i], atol=1e-9)
        assert (w, h) == (W, H)
    poses = [ma.pose_to_matrix(p) for p in out['magp/poses'].poses]
    np.testing.assert_allclose(poses, scene['cam_to_world'], atol=1e-9)
    pts, arr = cloud_xyz(out['magp/points'])
    assert set(arr.dtype.names) >= {'x', 'y', 'z', 'rgb', 'confidence'}
    assert len(pts) == 2 * W * H == result.num_points  # synth depth is valid everywhere
    assert np.percentile(surface_error(pts, scene), 99) < 0.002
    tokens = ma.tokens_from_msg(out['magp/tokens'])
    assert tokens.shape == (2, rec.tokens_per_view, rec.token_dim)
    assert result.missing == {'left': [], 'right': []}
    assert set(result.timings) == {'decode', 'model', 'backproject', 'serialise'}


def test_cloud_stride(scene, params, rec):
    p = Params.from_dict(dict(params.to_dict(), cloud_stride=3))
    result = Pipeline(rec, p).process(one_set(scene, p))
    pts, _ = cloud_xyz(dict(result)['magp/points'])
    assert len(pts) == result.num_points == 2 * (H // 3) * (-(-W // 3))
    assert np.percentile(surface_error(pts, scene), 99) < 0.002


def test_bad_image_skips_the_set_naming_the_topic(scene, params, rec):
    pipe = Pipeline(rec, params)
    s = one_set(scene, params)
    s.cameras[1].image.encoding = 'yuv422_yuy2'
    with pytest.raises(SkippedSet) as e:
        pipe.process(s)
    assert [(p.topic, p.category) for p in e.value.problems] == [('right/image_raw', 'image')]
    assert 'yuv422_yuy2' in str(e.value)
    s = one_set(scene, params)
    s.cameras[0].image.data = s.cameras[0].image.data[:-7]
    with pytest.raises(SkippedSet) as e:
        pipe.process(s)
    assert e.value.problems[0].topic == 'left/image_raw'


def test_bad_camera_info_and_depth_are_treated_as_missing(scene, params, rec):
    pipe = Pipeline(rec, params)
    s = one_set(scene, params)
    s.cameras[0].camera_info.k = np.zeros(9)  # uncalibrated
    nan = np.full((H, W), np.nan, np.float32)
    s.cameras[1].depth = depth_m(nan, 1, s.cameras[1].stamp_ns)
    result = pipe.process(s)
    assert {(p.topic, p.category) for p in result.problems} == {
        ('left/camera_info', 'intrinsics'), ('right/depth/image_raw', 'depth')}
    assert result.missing == {'left': ['camera_info'], 'right': ['depth']}
    out = dict(result)
    K, _, _, _, _ = ma.camera_info_to_intrinsics(out['left/magp/camera_info'])
    assert np.all(np.isfinite(K)) and K[0, 0] > 0  # predicted
    d = ma.depth_to_metres(out['right/magp/depth'])
    assert d.shape == (H, W) and np.isfinite(d).mean() > 0.99  # filled by the model
    # Depth of another aspect ratio is not registered to the image: refused.
    s = one_set(scene, params)
    s.cameras[0].depth = depth_m(scene['depth'][0][:, :100], 0, s.cameras[0].stamp_ns)
    result = pipe.process(s)
    assert [(p.topic, p.category) for p in result.problems] == [('left/depth/image_raw', 'size')]


def test_half_resolution_depth_is_resized_nearest(scene, params, rec):
    s = one_set(scene, params)
    half = cv2.resize(scene['depth'][0], (W // 2, H // 2), interpolation=cv2.INTER_NEAREST)
    s.cameras[0].depth = depth_m(half, 0, s.cameras[0].stamp_ns)
    result = Pipeline(rec, params).process(s)
    assert result.problems == []
    d = ma.depth_to_metres(dict(result)['left/magp/depth'])
    assert d.shape == (H, W)
    want = cv2.resize(half, (W, H), interpolation=cv2.INTER_NEAREST)
    np.testing.assert_array_equal(d, want)


def test_distorted_camera_is_rectified(scene, params, rec):
    # A plumb_bob camera: sample the pinhole render at the distorted pixels' rays.
    K = scene['K'][0]
    D = np.array([-0.12, 0.03, 0.001, -0.0005, 0.0])
    uv = np.stack(np.meshgrid(np.arange(W), np.arange(H)), -1).reshape(-1, 1, 2).astype(
        np.float64)
    und = cv2.undistortPoints(uv, K, D, P=K).reshape(H, W, 2).astype(np.float32)
    rgb_d = cv2.remap(scene['rgb'][0], und[..., 0], und[..., 1], cv2.INTER_LINEAR)
    dep_d = cv2.remap(scene['depth'][0], und[..., 0], und[..., 1], cv2.INTER_NEAREST,
                      borderValue=float('nan'))
    s = one_set(scene, params)
    c = s.cameras[0]
    c.image = ma.numpy_to_image(rgb_d, 'rgb8', header(c.stamp_ns, 'cam0_optical'))
    c.camera_info = ma.intrinsics_to_camera_info(K, W, H, header(c.stamp_ns, 'cam0_optical'),
                                                 D=D)
    c.depth = depth_m(dep_d, 0, c.stamp_ns)
    result = Pipeline(rec, params).process(s)
    assert result.problems == []
    out = dict(result)
    Ko, _, _, model, Do = ma.camera_info_to_intrinsics(out['left/magp/camera_info'])
    np.testing.assert_allclose(Ko, K, atol=1e-9)  # P of the input = K here
    assert not np.any(Do)
    # Rectified back, the depth is the pinhole depth again (away from the border).
    d = ma.depth_to_metres(out['left/magp/depth'])[10:-10, 10:-10]
    err = np.abs(d - scene['depth'][0][10:-10, 10:-10])
    assert np.median(err) < 0.002
    np.testing.assert_allclose(ma.pose_to_matrix(out['magp/poses'].poses[0]),
                               scene['cam_to_world'][0], atol=1e-9)


def test_cameras_of_different_sizes(params, rec):
    big = sample_views(seed=5, n_views=1, width=2 * W, height=2 * H, kind='tabletop')
    small = sample_views(seed=5, n_views=1, width=W, height=H, kind='tabletop')
    p = Params.from_dict({'cameras': ['left', 'right']})
    asm = InputAssembler(p)
    msgs = []
    for k in range(2):
        st = T0 + k * 100 * MS
        msgs.append(('right', 'camera_info', st, info(small, 0, st)))
        msgs.append(('left', 'image', st, ma.numpy_to_image(big['rgb'][0], 'rgb8',
                                                            header(st, 'cam0_optical'))))
        msgs.append(('right', 'image', st, ma.numpy_to_image(small['rgb'][0], 'rgb8',
                                                             header(st, 'cam1_optical'))))
    s = feed(asm, msgs)[0]
    out = dict(Pipeline(rec, p).process(s))
    assert (out['left/magp/depth'].width, out['left/magp/depth'].height) == (2 * W, 2 * H)
    assert (out['right/magp/depth'].width, out['right/magp/depth'].height) == (W, H)
    K, w, h, _, _ = ma.camera_info_to_intrinsics(out['right/magp/camera_info'])
    np.testing.assert_allclose(K, small['K'][0], atol=1e-6)
    # No pose given: the outputs are in the first camera's optical frame, and say so.
    assert out['magp/points'].header.frame_id == 'cam0_optical'
    np.testing.assert_allclose(ma.pose_to_matrix(out['magp/poses'].poses[0]), np.eye(4),
                               atol=1e-6)


def test_a_bag_loop_keeps_the_camera_info_and_depth_sent_before_its_first_image(scene, params):
    # camera info sent once, at the start of the recording (a latched driver); on each loop
    # it and the first depth arrive before the first image, which is what reveals the jump
    def loop(start, n):
        msgs = [(cam, kind, start + i * 2 * MS, make(scene, i, start + i * 2 * MS))
                for i, cam in enumerate(('left', 'right'))
                for kind, make in (('camera_info', info), ('depth', depth_mm))]
        return msgs + frames(scene, n, info_for=(), start=start)
    asm = InputAssembler(params)
    first = feed(asm, loop(T0, 20))
    again = feed(asm, loop(T0, 3)) + asm.flush()
    assert asm.resets == 1
    after = [s for s in again if s.stamp_ns < T0 + 1_000_000_000][-3:]
    assert [s.stamp_ns for s in after] == [T0 + k * 100 * MS for k in range(3)]
    for s in first[:1] + after:
        for c in s.cameras:
            assert c.camera_info is not None, (s.stamp_ns, c.name)
            assert ma.stamp_to_ns(c.depth.header.stamp) == c.stamp_ns
    # what came after the jump is not from the old loop: nothing stamped near its end survives
    assert all(st <= T0 + 500 * MS for cache in asm._caches.values() for st, _ in cache._items)


def test_model_threads_bound_numpy_scipy_and_opencv_blas_too():
    """The node's thread budget (every core but one) holds for the numpy / scipy / OpenCV work
    of a call as well as for torch: a BLAS team on every core stalls whenever DDS holds one.
    A fresh process, so nothing this one set before counts."""
    import ast
    import os
    import subprocess
    import sys

    if (os.cpu_count() or 1) < 2:
        pytest.skip('one core: every library already runs one thread')
    code = (
        "import torch\n"
        "from threadpoolctl import threadpool_info\n"
        "from magp_ros.params import Params\n"
        "from magp_ros.pipeline import default_threads, make_reconstructor\n"
        "before = {d['filepath']: d['num_threads'] for d in threadpool_info() if d['user_api'] == 'blas'}\n"
        "make_reconstructor(Params.from_dict({'cameras': ['a'], 'weights': ''}))\n"
        "after = {d['filepath']: d['num_threads'] for d in threadpool_info() if d['user_api'] == 'blas'}\n"
        "print(default_threads(), torch.get_num_threads(), max(before.values()), sorted(after.values()))\n")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, OMP_NUM_THREADS='', OPENBLAS_NUM_THREADS=''))
    assert out.returncode == 0, out.stderr[-2000:]
    budget, torch_threads, blas_before, blas_after = out.stdout.split(maxsplit=3)
    budget, after = int(budget), ast.literal_eval(blas_after)
    if int(blas_before) <= budget:
        pytest.skip(f'OpenBLAS starts with {blas_before} threads here, within the budget of {budget}')
    assert budget == os.cpu_count() - 1 and int(torch_threads) == budget
    # every OpenBLAS in the process (here numpy's, scipy's and OpenCV's own) at the budget
    assert after and all(n == budget for n in after), blas_after
