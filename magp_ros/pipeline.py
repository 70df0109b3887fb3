"""From per-camera messages to output messages, without a ROS graph.

The live node (`magp_ros.node`) and the bag replay (`magp_ros.replay`) share this module:

    assembler = InputAssembler(params)
    pipeline = Pipeline(make_reconstructor(params), params, classes)   # classes: see Pipeline
    for input_set in assembler.add(camera, kind, stamp_ns, msg):      # kind: image|camera_info|
        result = pipeline.process(input_set)                          #       depth|pose
        for topic, msg in result: ...                                 # relative output topics

`InputAssembler` (`magp_ros.assembler`) makes the input sets: images grouped by approximate
time, camera info, depth and poses attached by nearest stamp within ``slop``.

`Pipeline.process` decodes through `msg_adapters` (undistorting images whose CameraInfo has
distortion), runs the `Reconstructor` and builds the output messages with the target message
classes (rclpy's for the node, a rosbags typestore's for the replay).

`Pipeline.process` raises `SkippedSet` when a set
cannot be used (bad image, model refuses the input) and otherwise treats a bad camera info,
depth or pose as missing, listing it in ``result.problems``.
"""

from dataclasses import dataclass, field
import os
import time

import numpy as np

import msg_adapters
from magp_ros.engine.errors import InputError
from magp_ros.engine.geometry import scale_intrinsics
from msg_adapters import MessageFormatError
from magp_ros.assembler import CameraInput, Problem, SkippedSet

__all__ = ['OUTPUT_TYPES', 'Pipeline', 'PipelineResult', 'confidence_to_accuracy',
           'default_sets_in_flight', 'make_reconstructor', 'output_topics']


class PipelineResult(list):
    """The output ``(topic, msg)`` pairs (a list), plus what happened on the way.

    ``problems``: inputs treated as missing; ``timings``: seconds per stage (decode, model,
    backproject, serialise); ``missing``: camera -> list of input kinds the model did not get;
    ``stamp_ns`` and ``num_points`` (fused cloud size); ``scale_reliable``: camera -> whether
    its metric scale rests on enough evidence (the Reconstructor's `scale_reliable`).
    """

    def __init__(self, outputs=(), *, stamp_ns=0, problems=(), timings=None, missing=None,
                 num_points=0, scale_reliable=None):
        super().__init__(outputs)
        self.stamp_ns = stamp_ns
        self.problems = list(problems)
        self.timings = dict(timings or {})
        self.missing = dict(missing or {})
        self.num_points = num_points
        self.scale_reliable = dict(scale_reliable or {})


def default_threads():
    """Model threads when `num_threads` is 0: every core but one, at least one. The model shares
    the CPU with DDS, the executor and the robot's drivers, and an OpenMP team that needs every
    core stalls whenever another process holds one (2 cores, one busy: 2 threads took 1.5 s a
    forward, 1 thread 64 ms)."""
    return max(1, (os.cpu_count() or 1) - 1)


def default_sets_in_flight(num_threads=0):
    """Sets the node works on at once when `sets_in_flight` is 0: 2 where the model's threads
    (`num_threads`, 0 = `default_threads()`) leave a core for a second set, else 1. A second set
    fills the core the first leaves idle while it matches features or waits on a helper thread;
    two OpenMP teams sharing the cores would stall each other, so a model on every core runs
    alone."""
    return min(2, max(1, (os.cpu_count() or 1) // (num_threads or default_threads())))


def make_reconstructor(params):
    """The `Reconstructor` the parameters ask for (weights, device, resolution, threads)."""
    from magp_ros.engine.reconstructor import Reconstructor
    return Reconstructor(weights=params.weights or None, device=params.device,
                         resolution=params.resolution or None,
                         num_threads=params.num_threads or default_threads())


def output_topics(params):
    """Relative output topic -> message type ('pkg/msg/Name'), in publishing order."""
    from magp_ros.params import join_topic
    topics = {'magp/points': 'sensor_msgs/msg/PointCloud2'}
    for cam in params.cameras:
        topics[join_topic(cam, 'magp/depth')] = 'sensor_msgs/msg/Image'
        topics[join_topic(cam, 'magp/confidence')] = 'sensor_msgs/msg/Image'
        topics[join_topic(cam, 'magp/camera_info')] = 'sensor_msgs/msg/CameraInfo'
    topics['magp/poses'] = 'geometry_msgs/msg/PoseArray'
    if params.publish_tokens:
        topics['magp/tokens'] = 'sensor_msgs/msg/PointCloud2'
    return topics


OUTPUT_TYPES = ('sensor_msgs/msg/PointCloud2', 'sensor_msgs/msg/Image',
                'sensor_msgs/msg/CameraInfo', 'geometry_msgs/msg/PoseArray')


# -- synchronisation --------------------------------------------------------------------------

@dataclass
class _View:
    """One camera decoded for the model."""

    cam: CameraInput
    rgb: np.ndarray
    size: tuple                   # (W, H) of the published image
    frame_id: str
    K: np.ndarray = None          # intrinsics of `rgb` (rectified when rect is set)
    depth: np.ndarray = None      # metres, NaN invalid, at `size`
    T: np.ndarray = None          # model camera (rectified) to world
    rect_R: np.ndarray = None     # CameraInfo R when the image was rectified with R != I
    rect_P: np.ndarray = None     # CameraInfo P (3x4) when rectified
    problems: list = field(default_factory=list)


def confidence_to_accuracy(confidence, valid=None):
    """The ``<camera>/magp/confidence`` image: the model's confidence c (>= 1, the
    ``confidence`` field of magp/points) as the predicted accuracy 1 - 1/c of each depth pixel,
    float32 in [0, 1], the expected exp(-10 |log depth error|) (0.9 is about 1 % off, 0.5 about
    7 %); 0 where the depth is invalid (``valid`` False) or c is not finite."""
    c = np.asarray(confidence, dtype=np.float32)
    with np.errstate(divide='ignore', invalid='ignore'):
        acc = np.float32(1.0) - np.float32(1.0) / c
    good = np.isfinite(acc)
    if valid is not None:
        good &= valid
    return np.where(good, np.clip(acc, 0.0, 1.0), np.float32(0.0)).astype(np.float32)


def _rigid(R):
    T = np.eye(4)
    T[:3, :3] = R
    return T


class Pipeline:
    """`InputSet` -> output messages. ``classes``: the message family to build, anything
    `msg_adapters.msg_class` accepts: None (rclpy), an rclpy/rosbags message class, or a
    rosbags ``Typestore``.

    ``process(input_set)`` returns a `PipelineResult` (a list of ``(topic, msg)``) or raises
    `SkippedSet`. Not thread-safe: one thread calls `process`.
    """

    def __init__(self, reconstructor, params, classes=None):
        from magp_ros.params import join_topic
        self.rec = reconstructor
        self.params = params
        cl = msg_adapters.classes_like(classes) if not isinstance(
            classes, msg_adapters.classes.MessageClasses) else classes
        self.classes = cl
        self._Image = cl['sensor_msgs/msg/Image']
        self._CameraInfo = cl['sensor_msgs/msg/CameraInfo']
        self._PointCloud2 = cl['sensor_msgs/msg/PointCloud2']
        self._PoseArray = cl['geometry_msgs/msg/PoseArray']
        self._Pose = cl['geometry_msgs/msg/Pose']
        self._Header = cl['std_msgs/msg/Header']
        self._topics = {cam: (join_topic(cam, 'magp/depth'), join_topic(cam, 'magp/camera_info'),
                              join_topic(cam, 'magp/confidence'))
                        for cam in params.cameras}
        self._maps = {}  # camera -> (key, map1, map2) for undistortion

    # -- decode -------------------------------------------------------------------------------

    def _problem(self, view_or_cam, kind, category, text, problems):
        cam = view_or_cam if isinstance(view_or_cam, str) else view_or_cam.name
        problems.append(Problem(cam, kind, self.params.topic(cam, kind), category, text))

    def _decode(self, cam, problems):
        try:
            if msg_adapters.is_compressed(cam.image):
                rgb = msg_adapters.compressed_to_rgb(cam.image)
            else:
                rgb = msg_adapters.image_to_rgb(cam.image)
        except (MessageFormatError, ValueError) as exc:
            self._problem(cam.name, 'image', 'image', f'{exc}; set skipped', problems)
            return None
        h, w = rgb.shape[:2]
        if h == 0 or w == 0:
            self._problem(cam.name, 'image', 'image', 'empty image; set skipped', problems)
            return None
        frame_id = getattr(cam.image.header, 'frame_id', '') or cam.name
        v = _View(cam, rgb, (w, h), frame_id, T=cam.cam_to_world)
        if cam.camera_info is not None:
            self._intrinsics(v, problems)
        if cam.depth is not None:
            self._depth(v, problems)
        if v.rect_R is not None and v.T is not None:
            v.T = v.T @ _rigid(v.rect_R.T)  # world <- optical <- rectified
        return v

    def _intrinsics(self, v, problems):
        info = v.cam.camera_info
        try:
            K, w, h, model, D = msg_adapters.camera_info_to_intrinsics(info, image_size=v.size)
        except (MessageFormatError, ValueError) as exc:
            self._problem(v.cam.name, 'camera_info', 'intrinsics',
                          f'{exc}; intrinsics treated as missing', problems)
            return
        if not np.any(D != 0):
            v.K = K
            return
        binned = int(info.binning_x) > 1 or int(info.binning_y) > 1 or any(
            int(getattr(info.roi, f)) for f in ('x_offset', 'y_offset', 'width', 'height'))
        if binned:
            self._problem(v.cam.name, 'camera_info', 'distortion',
                          'distortion with binning/ROI is not supported; intrinsics treated '
                          'as missing', problems)
            return
        try:
            self._rectify(v, K, model, D)
        except (ValueError, MessageFormatError) as exc:
            self._problem(v.cam.name, 'camera_info', 'distortion',
                          f'{exc}; image used unrectified, intrinsics treated as missing',
                          problems)

    def _rectify(self, v, K, model, D):
        import cv2
        info = v.cam.camera_info
        R = np.asarray(info.r, dtype=np.float64).reshape(3, 3)
        P = np.asarray(info.p, dtype=np.float64).reshape(3, 4)
        if not np.any(R):
            R = np.eye(3)  # unset R: monocular camera
        if not (np.all(np.isfinite(P)) and P[0, 0] > 0 and P[1, 1] > 0):
            P = np.hstack([K, np.zeros((3, 1))])
        Kn = P[:, :3]
        w, h = v.size
        key = (model, K.tobytes(), D.tobytes(), R.tobytes(), Kn.tobytes(), w, h)
        cached = self._maps.get(v.cam.name)
        if cached is None or cached[0] != key:
            if model in ('plumb_bob', 'rational_polynomial'):
                m1, m2 = cv2.initUndistortRectifyMap(K, D, R, Kn, (w, h), cv2.CV_16SC2)
            elif model == 'equidistant':
                if D.size < 4:
                    raise ValueError(f'equidistant distortion needs 4 coefficients, got {D.size}')
                m1, m2 = cv2.fisheye.initUndistortRectifyMap(K, D[:4], R, Kn, (w, h),
                                                             cv2.CV_16SC2)
            else:
                raise ValueError(f'distortion model {model!r} is not supported (plumb_bob, '
                                 'rational_polynomial, equidistant)')
            cached = (key, m1, m2)
            self._maps[v.cam.name] = cached
        _, m1, m2 = cached
        v.rgb = cv2.remap(v.rgb, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        v.K = Kn.copy()
        v.rect_P = P
        if not np.allclose(R, np.eye(3)):
            v.rect_R = R

    def _depth(self, v, problems):
        import cv2
        try:
            if msg_adapters.is_compressed(v.cam.depth):
                d = msg_adapters.compressed_depth_to_metres(v.cam.depth)
            else:
                d = msg_adapters.depth_to_metres(v.cam.depth)
        except (MessageFormatError, ValueError) as exc:
            self._problem(v.cam.name, 'depth', 'depth', f'{exc}; depth treated as missing',
                          problems)
            return
        w, h = v.size
        dh, dw = d.shape[:2]
        if (dw, dh) != (w, h):
            if dw == 0 or dh == 0 or abs(dw / dh - w / h) > 0.01 * (w / h):
                self._problem(v.cam.name, 'depth', 'size',
                              f'depth is {dw} x {dh}, colour {w} x {h} (other aspect ratio, '
                              'not registered?); depth treated as missing', problems)
                return
            # Registered depth at another resolution: nearest keeps measured values unblended.
            d = cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST)
        if v.rect_P is not None:
            _, m1, m2 = self._maps[v.cam.name]
            d = cv2.remap(d, m1, m2, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=float('nan'))
        if not np.isfinite(d).any():
            self._problem(v.cam.name, 'depth', 'depth',
                          'no valid depth pixels (all 0/NaN/Inf); depth treated as missing',
                          problems)
            return
        v.depth = d

    # -- process ------------------------------------------------------------------------------

    def process(self, input_set):
        """Run one set; return a `PipelineResult` or raise `SkippedSet`."""
        import cv2
        t0 = time.perf_counter()
        problems = []
        views = [self._decode(cam, problems) for cam in input_set.cameras]
        if any(v is None for v in views):
            raise SkippedSet(problems)

        # The model takes one image size: bring other sizes to the first camera's (exact for
        # pinhole cameras: K scales per axis) and back afterwards.
        W, H = views[0].size
        images, Ks, depths = [], [], []
        for v in views:
            rgb, K, d = v.rgb, v.K, v.depth
            if v.size != (W, H):
                sx, sy = W / v.size[0], H / v.size[1]
                rgb = cv2.resize(rgb, (W, H), interpolation=cv2.INTER_AREA)
                K = None if K is None else scale_intrinsics(K, sx, sy)
                d = None if d is None else cv2.resize(d, (W, H), interpolation=cv2.INTER_NEAREST)
            images.append(rgb)
            Ks.append(K)
            depths.append(d)
        Ts = [v.T for v in views]
        t1 = time.perf_counter()
        try:
            out = self.rec(images, K=Ks, cam_to_world=Ts, depth=depths, points=False)
        except ValueError as exc:     # InputError names the view at fault; other failures: the set's
            view = exc.view if isinstance(exc, InputError) else None
            at = view if view is not None and view < len(views) else 0
            cam = input_set.cameras[at].name
            problems.append(Problem(cam, 'model', '', 'model', f'model refused the input: {exc}'))
            raise SkippedSet(problems) from None
        t2 = time.perf_counter()

        # No pose known anywhere: the model's world is the first (model) camera; say so.
        posed = any(v.T is not None for v in views)
        world = self.params.world_frame if posed else views[0].frame_id
        fix = None
        if not posed and views[0].rect_R is not None:
            fix = _rigid(views[0].rect_R.T)  # rectified camera 0 -> its optical frame

        depth_out, conf_out, K_out, T_out = [], [], [], []
        for i, v in enumerate(views):
            d = out['depth'][i]
            c = out['confidence'][i]
            K = out['K'][i]
            T = out['cam_to_world'][i]
            if fix is not None:
                T = fix @ T
            if v.size != (W, H):
                d = cv2.resize(d, v.size, interpolation=cv2.INTER_NEAREST)
                c = cv2.resize(np.ascontiguousarray(c, dtype=np.float32), v.size,
                               interpolation=cv2.INTER_NEAREST)
                K = scale_intrinsics(K, v.size[0] / W, v.size[1] / H)
            ok = np.isfinite(d) & (d > 0)
            depth_out.append(d if ok.all() else np.where(ok, d, np.nan).astype(np.float32))
            conf_out.append(confidence_to_accuracy(c, ok))
            K_out.append(K)
            if v.rect_R is not None:
                T = T @ _rigid(v.rect_R)  # back to the optical frame the extrinsics describe
            T_out.append(T)
        # The fused cloud: every stride-th pixel of every view; points_to_pointcloud2 drops
        # the non-finite ones, so invalid depth is marked NaN.
        from magp_ros.engine.geometry import backproject, subsampled_intrinsics
        n = self.params.cloud_stride
        D = out['depth'][:, ::n, ::n]
        # pixel (n j, n i) of the full view is pixel (j, i) of the subsampled one: K / n
        pts = np.stack([backproject(D[i], subsampled_intrinsics(out['K'][i], n), out['cam_to_world'][i])
                        for i in range(len(D))])
        bad = ~(np.isfinite(D) & (D > 0))
        if fix is not None:
            pts = pts @ fix[:3, :3].T.astype(np.float32)
        if bad.any():
            pts = pts.copy()
            pts[bad] = np.nan
        cols = np.stack([im[::n, ::n] for im in images]).reshape(-1, 3)
        confs = np.ascontiguousarray(out['confidence'][:, ::n, ::n], dtype=np.float32).reshape(-1)
        pts = np.ascontiguousarray(pts, dtype=np.float32).reshape(-1, 3)
        t3 = time.perf_counter()

        outputs = []
        stamp = input_set.stamp_ns
        header = msg_adapters.make_header(stamp, world, self._Header)
        # packed (20 bytes a point, not 32): the largest output, serialised, sent and
        # compressed every set; readers go by the field offsets
        cloud = msg_adapters.points_to_pointcloud2(pts, cols, header=header,
                                                   cls=self._PointCloud2,
                                                   fields_extra={'confidence': confs},
                                                   packed=True)
        num_points = int(cloud.width) * int(cloud.height)
        outputs.append(('magp/points', cloud))
        for i, v in enumerate(views):
            h = msg_adapters.make_header(v.cam.stamp_ns, v.frame_id, self._Header)
            depth_topic, info_topic, conf_topic = self._topics[v.cam.name]
            outputs.append((depth_topic, msg_adapters.numpy_to_image(
                depth_out[i], '32FC1', header=h, cls=self._Image)))
            outputs.append((conf_topic, msg_adapters.numpy_to_image(
                conf_out[i], '32FC1', header=h, cls=self._Image)))
            P = None
            if v.rect_P is not None and v.K is not None and out['given']['K'][i]:
                P = v.rect_P  # keep the stereo baseline term of the rectified camera
            info = msg_adapters.intrinsics_to_camera_info(
                K_out[i], v.size[0], v.size[1], header=h, cls=self._CameraInfo, P=P)
            if v.rect_R is not None:
                info.r = v.rect_R.reshape(-1).copy()
            outputs.append((info_topic, info))
        poses = [msg_adapters.matrix_to_pose(T, cls=self._Pose) for T in T_out]
        outputs.append(('magp/poses', self._PoseArray(header=header, poses=poses)))
        if self.params.publish_tokens:
            outputs.append(('magp/tokens', msg_adapters.tokens_to_msg(
                np.ascontiguousarray(out['tokens'], dtype=np.float32), header=header,
                cls=self._PointCloud2)))
        t4 = time.perf_counter()

        missing = {}
        for i, v in enumerate(views):
            miss = []
            if self.params.use_camera_info and v.K is None:
                miss.append('camera_info')
            if self.params.use_depth and v.depth is None:
                miss.append('depth')
            if v.T is None:
                miss.append('pose')
            missing[v.cam.name] = miss
        return PipelineResult(
            outputs, stamp_ns=stamp, problems=problems, missing=missing, num_points=num_points,
            scale_reliable={v.cam.name: bool(out['scale_reliable'][i]) for i, v in enumerate(views)},
            timings={'decode': t1 - t0, 'model': t2 - t1, 'backproject': t3 - t2,
                     'serialise': t4 - t3})
