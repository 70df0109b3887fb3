"""magp_node: live metric geometry from a robot's cameras.

    ros2 run magp_ros magp_node --ros-args -p cameras:="[head, wrist]" \
        --params-file config/magp.yaml

Thin around `magp_ros.pipeline`: parameters (`magp_ros.params`), one subscription per camera
input (sensor-data QoS, relative topics so ``__ns`` and remapping work), an `InputAssembler` on
the executor thread, and ``sets_in_flight`` worker threads running the `Pipeline` on complete
sets, taken and published in order (callbacks never wait for the model; at most
``queue_depth`` sets wait, and one pushed out before a worker takes it counts as dropped).
Diagnostics on /diagnostics at 1 Hz. Bad input is logged, throttled per topic and problem,
and never stops the node.

`magp_ros.params.RUNTIME_PARAMS` (slop, min_frame_period, max_rate, queue_depth, cloud_stride,
publish_tokens) can be set while the node runs (``ros2 param set``); the others are read-only.
A change is checked with the rest of the parameters (`Params.updated`) and takes effect from
the next set on: the synchroniser's from the next image, the worker's from the next set it
takes.
"""

from collections import deque
import sys
import threading
import time

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rcl_interfaces.msg import SetParametersResult

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseArray, PoseStamped
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2

import msg_adapters
from magp_ros.params import NODE_NAME, RUNTIME_PARAMS, declare_parameters
from magp_ros.assembler import InputAssembler, Problem, SetQueue, SkippedSet
from magp_ros.pipeline import Pipeline, default_sets_in_flight, make_reconstructor, output_topics

__all__ = ['MagpNode', 'main']

INPUT_TYPES = {'image': Image, 'camera_info': CameraInfo, 'depth': Image, 'pose': PoseStamped}
# compressed / compressedDepth transports (image_transport's topic + '/compressed' ...)
COMPRESSED_TYPE = CompressedImage
OUTPUT_TYPES = {'sensor_msgs/msg/PointCloud2': PointCloud2, 'sensor_msgs/msg/Image': Image,
                'sensor_msgs/msg/CameraInfo': CameraInfo,
                'geometry_msgs/msg/PoseArray': PoseArray}
SHUTDOWN_GRACE_S = 1.0  # an error this close before the context shuts down is part of the shutdown
WARN_PERIOD_S = 5.0   # one warning per topic and problem per this many seconds
FORWARD_JUMP_NS = 1_000_000_000  # an image this much newer than the last one: a gap
STAGES = ('arrival', 'sync', 'queue', 'decode', 'model', 'backproject', 'serialise', 'publish')


class _Stats:
    """Counters and samples between two diagnostics ticks (guarded by the node's lock)."""

    def __init__(self):
        self.received = {}
        self.published = 0
        self.latency_ms = []
        self.stages_ms = {s: [] for s in STAGES}

    def stage(self, name, seconds):
        self.stages_ms[name].append(seconds * 1e3)


def _percentile(values, q):
    if not values:
        return float('nan')
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q / 100.0 * (len(v) - 1))))]


class MagpNode(Node):
    """The node; `main` runs it. ``stop`` ends the worker thread (call before destroy_node)."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.params = p = declare_parameters(self)
        log = self.get_logger()
        log.info(f'loading the model (weights: {p.weights or "shipped"}, device: {p.device})')
        rec = make_reconstructor(p)
        # one Pipeline per worker around the one model: each worker's set runs with the
        # parameters it was taken with
        n_workers = p.sets_in_flight or default_sets_in_flight(p.num_threads)
        self._pipelines = [Pipeline(rec, p, classes=None) for _ in range(n_workers)]
        self.pipeline = self._pipelines[0]
        self.assembler = InputAssembler(p, report=self._report)

        self._lock = threading.Lock()
        self._stats = _Stats()
        self._tick = time.monotonic()
        self._warned = {}              # (topic, category) -> (last monotonic, suppressed count)
        # ((camera, stamp_ns), monotonic receive time, clock receive time ns) of images
        self._recv = deque(maxlen=64)
        # Totals since start. Every set the synchroniser completes ends up in exactly one of
        # published / dropped / skipped, or is in flight (waiting in the slot or running):
        # the diagnostics give all of them, so a soak can account for every set.
        self.sets_dropped = 0          # pushed out of the worker's queue before being processed
        self.sets_skipped = 0          # refused by the pipeline (bad input) or failed
        self.sets_published = 0
        self._in_flight = 0            # sets the workers are processing
        self._received = {}            # topic -> messages received (total)
        self._bad_stamps = 0           # messages dropped before the assembler (bad stamp)
        self._last_image = {}          # camera -> last image stamp (ns), for forward jumps
        self._image_size = {}          # camera -> 'WxH' of its last image
        self.time_jumps_forward = 0
        self._problem_counts = {}      # (resolved topic or camera, category) -> total
        self._last_problem = ''
        self._missing = {cam: [] for cam in p.cameras}
        self._scale_reliable = {}

        self._out_qos = out_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=3,
            reliability=(ReliabilityPolicy.RELIABLE if p.output_reliability == 'reliable'
                         else ReliabilityPolicy.BEST_EFFORT))
        self._pubs = {topic: self.create_publisher(OUTPUT_TYPES[t], topic, out_qos)
                      for topic, t in output_topics(p).items()}
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)

        self._input_topics = []
        for cam in p.cameras:
            for kind in p.input_kinds():
                topic = p.topic(cam, kind)
                self._input_topics.append(topic)
                msg_type = INPUT_TYPES[kind] if p.transport(cam, kind) == 'raw' else \
                    COMPRESSED_TYPE
                self.create_subscription(msg_type, topic,
                                         self._make_callback(cam, kind, topic),
                                         qos_profile_sensor_data)

        self._cond = threading.Condition(threading.RLock())
        self._pending = SetQueue(p.queue_depth)   # (set, queued, sync_s, arrival_s)
        # What the worker runs the next set with (under _cond): runtime parameter changes
        # reach the pipeline between two sets, never during one.
        self._worker_params = p
        self._stopping = False
        self._last_start = None        # when a worker last took a set (max_rate spacing)
        # Sets are numbered as the workers take them and published in that order: a worker
        # whose set finishes first waits for its predecessor's turn to end.
        self._taken = 0
        self._turn = 0
        self._workers = [threading.Thread(target=self._work, args=(pipe,), name=f'magp_worker{i}',
                                          daemon=True) for i, pipe in enumerate(self._pipelines)]
        for w in self._workers:
            w.start()
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        # Wall-clock timer: diagnostics keep coming under use_sim_time without /clock.
        self.create_timer(1.0, self._diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))

        resolved = [self.resolve_topic_name(t) for t in self._input_topics]
        log.info(f'ready: cameras {list(p.cameras)}, inputs {resolved}, outputs '
                 f'{[self.resolve_topic_name(t) for t in self._pubs]} in '
                 f'{p.world_frame!r}; model input {self.pipeline.rec.input_size}, '
                 f'{len(self._workers)} set(s) in flight')

    # -- runtime parameters (executor thread) -------------------------------------------------

    @staticmethod
    def _ours(parameters):
        return {prm.name: prm.value for prm in parameters if prm.name in RUNTIME_PARAMS}

    def _check_parameters(self, parameters):
        # rclpy has already refused read-only ones and values outside the descriptors' ranges;
        # this checks the new values with all the others (and integers given for doubles).
        changes = self._ours(parameters)
        if changes:
            try:
                self.params.updated(changes)
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters):
        changes = self._ours(parameters)
        if not changes:
            return
        p = self.params.updated(changes)
        if p.publish_tokens and 'magp/tokens' not in self._pubs:
            # started with publish_tokens false: the publisher comes when it is first needed
            self._pubs['magp/tokens'] = self.create_publisher(
                PointCloud2, 'magp/tokens', self._out_qos)
        # The synchroniser and the assembler run on this thread: from the next message on.
        self.assembler.params = p
        self.assembler.sync.slop_ns = p.slop_ns
        # sync.py takes min_period_ns at construction only; same per-key list it builds
        self.assembler.sync._min_period = [p.min_frame_period_ns] * len(p.cameras)
        with self._cond:
            self._pending.depth = p.queue_depth
            while len(self._pending) > p.queue_depth:   # the oldest waiting sets go
                self._pending.take()
                self.sets_dropped += 1
            self._worker_params = p
            self._cond.notify_all()
        self.params = p
        self.get_logger().info(
            'parameters set: ' + ', '.join(f'{k}={v!r}' for k, v in sorted(changes.items())))

    # -- inputs (executor thread) -------------------------------------------------------------

    def _make_callback(self, cam, kind, topic):
        def callback(msg):
            now = time.monotonic()
            with self._lock:
                self._stats.received[topic] = self._stats.received.get(topic, 0) + 1
                self._received[topic] = self._received.get(topic, 0) + 1
            try:
                stamp = msg_adapters.stamp_to_ns(msg.header.stamp)
            except (msg_adapters.MessageFormatError, ValueError) as exc:
                self._bad_stamps += 1
                self._report(Problem(cam, kind, topic, 'stamp', f'{exc}; message dropped'))
                return
            if kind == 'image':
                self._recv.append(((cam, stamp), now, self.get_clock().now().nanoseconds))
                if hasattr(msg, 'width'):  # a CompressedImage's size is known once decoded
                    self._image_size[cam] = f'{msg.width}x{msg.height}'
                else:
                    self._image_size[cam] = 'compressed'
                last = self._last_image.get(cam)
                self._last_image[cam] = stamp
                if last is not None and stamp - last > FORWARD_JUMP_NS:
                    # Not an error (a camera resuming, a bag skipping ahead), but worth knowing.
                    self.time_jumps_forward += 1
                    self._report(Problem(cam, kind, topic, 'time_jump_forward',
                                         f'stamps jumped forward by {(stamp - last) / 1e9:.3f} s '
                                         '(gap in the stream or clock jump)'))
            try:
                sets = self.assembler.add(cam, kind, stamp, msg)
            except Exception as exc:  # noqa: BLE001 - an exception here would end spin()
                self._report(Problem(cam, kind, topic, f'internal:{type(exc).__name__}',
                                     f'{type(exc).__name__}: {exc}; message dropped'))
                return
            for s in sets:
                self._submit(s, now)
        return callback

    def _submit(self, input_set, now):
        keys = {(c.name, c.stamp_ns) for c in input_set.cameras}
        arrived = [(t, c) for key, t, c in self._recv if key in keys]
        sync_s = now - max(arrived)[0] if arrived else 0.0
        # stamp -> the set's last image received: the sensor's and the transport's share of the
        # latency, before this node can do anything
        arrival_s = (max(c for _, c in arrived) - input_set.stamp_ns) / 1e9 if arrived else 0.0
        with self._cond:
            self.sets_dropped += self._pending.put((input_set, time.monotonic(), sync_s,
                                                    arrival_s))
            self._cond.notify_all()

    # -- worker threads -----------------------------------------------------------------------

    def _work(self, pipeline):
        while True:
            with self._cond:
                while not self._stopping:
                    p = self._worker_params
                    period = 1.0 / p.max_rate if p.max_rate > 0 else 0.0
                    # max_rate may have changed meanwhile
                    next_start = 0.0 if self._last_start is None else self._last_start + period
                    now = time.monotonic()
                    if self._pending and now >= next_start:
                        break
                    self._cond.wait(next_start - now if self._pending else None)
                if self._stopping:
                    return
                # Under a rate cap the newest set goes next: the queue only rides out a
                # slow model, it must not make a capped output lag behind its input.
                item, dropped = self._pending.take(newest=period > 0)
                self.sets_dropped += dropped
                input_set, queued, sync_s, arrival_s = item
                ticket, self._taken = self._taken, self._taken + 1
                self._in_flight += 1
                start = self._last_start = time.monotonic()
                pipeline.params = p     # cloud_stride, publish_tokens: from this set on
            published = False
            try:
                result = self._process(pipeline, input_set)
                if self._wait_for_turn(ticket) and result is not None:
                    self._publish(result, sync_s, start - queued, arrival_s)
                    published = True
            except Exception as exc:  # noqa: BLE001 - the node must outlive any one set
                if self._stopping or not rclpy.ok(context=self.context):
                    return
                self._report(Problem(
                    input_set.cameras[0].name, 'model', '', f'internal:{type(exc).__name__}',
                    f'processing the set at {input_set.stamp_ns / 1e9:.6f} s failed: '
                    f'{type(exc).__name__}: {exc}'))
            finally:
                # Counted together with leaving the worker, so a diagnostics snapshot never
                # sees a set twice (in flight and done) or not at all.
                # A skipped or failed set ends its turn in order too.
                with self._cond:
                    self._wait_for_turn(ticket)
                    self._turn = ticket + 1
                    self._in_flight -= 1
                    if published:
                        self.sets_published += 1
                    else:
                        self.sets_skipped += 1
                    self._cond.notify_all()

    def _wait_for_turn(self, ticket):
        """Wait until every set taken before this one is published or skipped; False when the
        node stops meanwhile. (`_cond`'s lock is reentrant: callers may hold it.)"""
        with self._cond:
            while self._turn < ticket and not self._stopping:
                self._cond.wait()
            return not self._stopping

    def _process(self, pipeline, input_set):
        """The set's `PipelineResult`, or None when it is skipped (its problems reported)."""
        try:
            return pipeline.process(input_set)
        except SkippedSet as exc:
            for problem in exc.problems:
                self._report(problem)
            return None

    def _publish(self, result, sync_s, queue_s, arrival_s):
        """Publish one processed set and count its timings."""
        for problem in result.problems:
            self._report(problem)
        t0 = time.perf_counter()
        for topic, msg in result:
            self._pubs[topic].publish(msg)
        publish_s = time.perf_counter() - t0
        latency_ms = (self.get_clock().now().nanoseconds - result.stamp_ns) / 1e6
        with self._lock:
            st = self._stats
            st.published += 1
            st.latency_ms.append(latency_ms)
            st.stage('arrival', arrival_s)
            st.stage('sync', sync_s)
            st.stage('queue', queue_s)
            for name, seconds in result.timings.items():
                st.stage(name, seconds)
            st.stage('publish', publish_s)
            self._missing = result.missing
            self._scale_reliable = result.scale_reliable

    def stop(self):
        """Stop the workers (waits for the sets in progress)."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        for w in self._workers:
            w.join(timeout=10.0)

    # -- problems and diagnostics -------------------------------------------------------------

    def _report(self, problem):
        key = (problem.topic or problem.camera, problem.category)
        now = time.monotonic()
        where = self.resolve_topic_name(problem.topic) if problem.topic else problem.camera
        with self._lock:
            count_key = (where, problem.category)
            self._problem_counts[count_key] = self._problem_counts.get(count_key, 0) + 1
            self._last_problem = f'{where}: {problem.text}'
            last, suppressed = self._warned.get(key, (None, 0))
            if last is not None and now - last < WARN_PERIOD_S:
                self._warned[key] = (last, suppressed + 1)
                return
            self._warned[key] = (now, 0)
        more = f' ({suppressed} similar in the last {WARN_PERIOD_S:.0f} s)' if suppressed else ''
        # Throttled here per topic and problem; rclpy's throttle is per call site only.
        self.get_logger().warning(f'{where}: {problem.text}{more}')

    def _diagnostics(self):
        now = time.monotonic()
        with self._lock:
            st, self._stats = self._stats, _Stats()
            dt = max(now - self._tick, 1e-3)
            self._tick = now
            missing = dict(self._missing)
            scale_reliable = dict(self._scale_reliable)
            received = dict(self._received)
            problem_counts = dict(self._problem_counts)
            last_problem = self._last_problem
        with self._cond:
            published, dropped, skipped = (self.sets_published, self.sets_dropped,
                                           self.sets_skipped)
            in_flight = len(self._pending) + self._in_flight
            waiting = len(self._pending)
        queues = self.assembler.queue_sizes()
        kv = []

        def add(key, value):
            kv.append(KeyValue(key=key, value=str(value)))

        def name(topic):
            return self.resolve_topic_name(topic)

        silent = [t for t in self._input_topics if not st.received.get(t)]
        level, message = DiagnosticStatus.OK, 'publishing'
        any_input = any(st.received.values())
        if st.published == 0:
            no_images = [name(self.params.topic(c, 'image')) for c in self.params.cameras
                         if self.params.topic(c, 'image') in silent]
            level = DiagnosticStatus.WARN
            if not any_input:
                message = 'no input'
            elif no_images:
                message = f'no output: no images on {", ".join(no_images)}'
            else:
                message = 'no output: waiting for a synchronised set'
        elif any(missing.get(c) for c in missing):
            message = 'publishing; some inputs missing (placeholders used)'
        unsure = [c for c in self.params.cameras if scale_reliable.get(c) is False]
        if st.published and unsure:
            level = DiagnosticStatus.WARN
            message += f'; metric scale unreliable: {", ".join(unsure)}'
        for cam in self.params.cameras:
            if cam in scale_reliable:
                add(f'scale reliable {cam}', str(scale_reliable[cam]).lower())
        for topic in self._input_topics:
            add(f'input rate {name(topic)} (Hz)', f'{st.received.get(topic, 0) / dt:.2f}')
        add('output rate (Hz)', f'{st.published / dt:.2f}')
        add('latency p50 (ms)', f'{_percentile(st.latency_ms, 50):.1f}')
        add('latency p95 (ms)', f'{_percentile(st.latency_ms, 95):.1f}')
        add('silent inputs', ', '.join(name(t) for t in silent) or 'none')
        # Totals since start: images received -> sets synchronised (or images unmatched /
        # still queued) -> published, dropped, skipped or in flight.
        for topic in self._input_topics:
            add(f'received {name(topic)}', received.get(topic, 0))
        add('messages with bad stamps', self._bad_stamps)
        add('sets synchronised', self.assembler.sets)
        add('sets published', published)
        add('sets dropped (model busy)', dropped)
        add('sets skipped (bad input)', skipped)
        add('sets in flight', in_flight)
        add('images unmatched (sync)', self.assembler.sync.dropped)
        for cam in self.params.cameras:
            add(f'images unmatched {cam}', self.assembler.sync.dropped_per_key[cam])
        add('time jumps (resets)', self.assembler.resets)
        add('time jumps forward', self.time_jumps_forward)
        for cam in self.params.cameras:
            add(f'queue sync {cam}', queues['sync'][cam])
        add('queue held set', queues['held'])
        add('queue worker', waiting)
        add('queue cached inputs', queues['cached'])
        for (where, category), n in sorted(problem_counts.items()):
            add(f'problems {where} ({category})', n)
        add('last problem', last_problem or 'none')
        for cam in self.params.cameras:
            add(f'image size {cam}', self._image_size.get(cam, 'none'))
            add(f'missing {cam}', ', '.join(missing.get(cam) or []) or 'none')
        for stage in STAGES:
            add(f'stage {stage} p50 (ms)', f'{_percentile(st.stages_ms[stage], 50):.2f}')
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [DiagnosticStatus(level=level, name=f'{self.get_name()}: pipeline',
                                       message=message, hardware_id=self.get_fully_qualified_name(),
                                       values=kv)]
        self._diag_pub.publish(msg)


def _help_text():
    from magp_ros.params import EXTRINSICS_DESCRIPTION, SPECS
    lines = ['parameters (--ros-args -p NAME:=VALUE, or --params-file FILE):']
    for spec in SPECS:
        default = '' if spec.default is None else f' (default: {spec.default!r})'
        lines.append(f'  {spec.name} [{spec.type}]{default}: {spec.description}')
    lines.append(f'  extrinsics.<camera> [double[]]: {EXTRINSICS_DESCRIPTION}')
    from magp_ros.params import TRANSPORT_DESCRIPTIONS
    lines.append(f'  image_transport.<camera> [string]: {TRANSPORT_DESCRIPTIONS["image"]}')
    lines.append(f'  depth_transport.<camera> [string]: {TRANSPORT_DESCRIPTIONS["depth"]}')
    return '\n'.join(lines)


def _shutting_down(grace_s):
    """Whether the context shuts down within grace_s. A callback running when SIGINT arrives
    fails on handles rclpy's signal handler is tearing down (a RuntimeError, before rclpy.ok()
    turns False); that is the shutdown asked for, not an error to report."""
    end = time.monotonic() + grace_s
    try:
        while rclpy.ok():
            if time.monotonic() >= end:
                return False
            time.sleep(0.02)
    except KeyboardInterrupt:       # the SIGINT itself, arriving while we wait
        pass
    return True


def main(args=None):
    """Console script ``magp_node``; returns the exit code."""
    import argparse
    from rclpy.utilities import remove_ros_args
    argv = list(sys.argv if args is None else ['magp_node', *args])
    parser = argparse.ArgumentParser(
        prog='magp_node', formatter_class=argparse.RawDescriptionHelpFormatter,
        description='Metric depth, camera poses, a fused point cloud and geometry tokens from '
                    'synchronised camera images (MAGP). Topics: README "Topics".',
        epilog=_help_text())
    parser.parse_args(remove_ros_args(argv)[1:])  # --help exits here, before any ROS set-up

    rclpy.init(args=argv)
    node = None
    code = 0
    try:
        node = MagpNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # noqa: BLE001 - startup problems end in one clear line
        if not _shutting_down(SHUTDOWN_GRACE_S):
            code = 1
            rclpy.logging.get_logger(NODE_NAME).fatal(f'{type(exc).__name__}: {exc}')
    finally:
        if node is not None:
            node.stop()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
