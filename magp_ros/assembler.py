"""Grouping the cameras' messages into input sets, without a ROS graph.

`InputAssembler` groups the cameras' images with the approximate-time synchroniser
(`magp_ros.sync`, message_filters' ApproximateTime semantics) and attaches camera info,
depth and poses by nearest stamp within ``slop``. A camera that sends no depth (or camera
info, or pose) is not waited for: the model's placeholder stands in. Bad input never raises
out of `InputAssembler.add` except for the synchroniser's own `StampOrderError` (reported
and handled inside); problems are `Problem` records naming the camera, topic and what is
wrong. `SetQueue` holds the complete sets waiting for the model.
"""

from collections import deque
from dataclasses import dataclass

import numpy as np

import msg_adapters
from msg_adapters import MessageFormatError
from magp_ros.sync import ApproximateTimeSynchronizer, NearestCache, OutOfOrderError, \
    TimeJumpError

__all__ = ['AUX_KINDS', 'CameraInput', 'InputAssembler', 'InputSet', 'KINDS', 'Problem', 'SetQueue',
           'SkippedSet']

KINDS = ('image', 'camera_info', 'depth', 'pose')
AUX_KINDS = ('camera_info', 'depth', 'pose')
# An auxiliary stream counts as live for a camera while its newest stamp is this close to
# the image stamp; only live streams are waited for.
AUX_LIVE_NS = 1_000_000_000
NS = 1_000_000_000


@dataclass(frozen=True)
class Problem:
    """One input problem: which camera and topic, a short category, and what is wrong."""

    camera: str
    kind: str         # image | camera_info | depth | pose | model
    topic: str        # relative input topic (or '' for the model)
    category: str     # e.g. 'encoding', 'size', 'intrinsics', 'stamp_back', 'time_jump'
    text: str

    def __str__(self):
        where = self.topic or self.camera
        return f'{where}: {self.text}'


class SkippedSet(ValueError):
    """The set could not be processed; ``problems`` says why (one or more `Problem`)."""

    def __init__(self, problems):
        self.problems = list(problems)
        super().__init__('; '.join(str(p) for p in self.problems))

    def __reduce__(self):            # rebuilt from its problems (it crosses replay workers)
        return SkippedSet, (self.problems,)


@dataclass
class CameraInput:
    """One camera's messages in a synchronised set (None = not available)."""

    name: str
    stamp_ns: int                  # the image's stamp
    image: object                  # sensor_msgs/Image or CompressedImage (image_transport)
    camera_info: object = None     # sensor_msgs/CameraInfo
    depth: object = None           # sensor_msgs/Image 16UC1 / 32FC1, or compressedDepth
    cam_to_world: np.ndarray = None  # 4x4, from pose_topic or extrinsics.<camera>
    pose_source: str = None        # 'topic' | 'extrinsics' | None


@dataclass
class InputSet:
    """A synchronised set, cameras in ``params.cameras`` order. ``stamp_ns`` = first camera's
    image stamp; fused outputs carry it, per-camera outputs their own image's stamp."""

    stamp_ns: int
    cameras: list


class SetQueue:
    """Complete sets waiting for a busy model, oldest first, at most ``depth`` of them.

    `put` pushes out the oldest waiting set when full; `take` hands over the oldest, or
    with ``newest=True`` (a rate cap) the newest, pushing out the older ones. Both return
    how many sets they pushed out, so the caller can count every set. Not thread-safe: the
    node calls it under its own lock.
    """

    def __init__(self, depth):
        if depth < 1:
            raise ValueError(f'SetQueue depth must be >= 1, got {depth}')
        self.depth = depth
        self._items = deque()

    def __len__(self):
        return len(self._items)

    def put(self, item):
        """Queue ``item``; returns the number of sets pushed out (0 or 1)."""
        dropped = 0
        if len(self._items) >= self.depth:
            self._items.popleft()
            dropped = 1
        self._items.append(item)
        return dropped

    def take(self, newest=False):
        """(item, sets pushed out). Raises IndexError when empty."""
        dropped = 0
        while newest and len(self._items) > 1:
            self._items.popleft()
            dropped += 1
        return self._items.popleft(), dropped


class InputAssembler:
    """Feed ``add(camera, kind, stamp_ns, msg)``; get complete `InputSet` s back.

    Images of all cameras are matched by `ApproximateTimeSynchronizer` (``slop``,
    ``min_frame_period``). A complete set is held back while a live auxiliary stream of one
    of its cameras (camera info, depth, pose that arrived within the last second; in the first
    second of images, also one not heard from yet) has not yet reached the image stamp, so
    that its matching message can still come; it is released when they arrive, when the next
    set completes, or on `flush`. Stamps jumping back by more than a second (bag loop,
    simulation reset) reset the synchroniser and forget the auxiliary messages of the old
    timeline (see `reset`).

    ``report``: called with each `Problem` (default: appended to ``self.problems``).
    Counters: ``sets`` (emitted), ``resets``, ``rejected`` (messages not used: out of order,
    unknown camera); ``sync.dropped`` counts images the synchroniser could not match.
    """

    def __init__(self, params, report=None, queue_size=10, cache_size=30):
        self.params = params
        self.cameras = list(params.cameras)
        self.kinds = set(params.input_kinds())
        self.problems = []
        self._report = report or self.problems.append
        self.sync = ApproximateTimeSynchronizer(
            self.cameras, params.slop_ns, queue_size,
            min_period_ns=params.min_frame_period_ns or None)
        self._caches = {(cam, kind): NearestCache(cache_size)
                        for cam in self.cameras for kind in AUX_KINDS}
        self._held = None
        self._start_ns = None          # the first image's stamp (of this timeline)
        self.sets = 0
        self.resets = 0
        self.rejected = 0

    def add(self, camera, kind, stamp_ns, msg):
        """Add one message; return the sets it completes (a list, oldest first)."""
        if camera not in self.cameras or kind not in KINDS:
            self.rejected += 1
            raise ValueError(f'unknown input {camera!r}/{kind!r}; cameras are {self.cameras}')
        if kind != 'image':
            self._caches[camera, kind].add(stamp_ns, msg)
            return self._release(force=False)
        if self._start_ns is None:
            self._start_ns = stamp_ns
        try:
            sets = self.sync.add(camera, stamp_ns, msg)
        except TimeJumpError as exc:
            self._problem(camera, 'image', 'time_jump',
                          f'time jumped back by {(exc.last_ns - stamp_ns) / NS:.3f} s; '
                          'synchroniser reset')
            out = self.flush()
            self.reset(stamp_ns)
            self.resets += 1
            return out + self._complete(self.sync.add(camera, stamp_ns, msg))
        except OutOfOrderError as exc:
            self.rejected += 1
            self._problem(camera, 'image', 'stamp_back',
                          f'stamp {stamp_ns / NS:.6f} s is {(exc.last_ns - stamp_ns) / 1e6:.1f} '
                          'ms older than the previous image; dropped')
            return []
        return self._complete(sets)

    def flush(self):
        """End of a bag, or before a reset: the sets the synchroniser can still complete
        from what it holds (it would otherwise wait for messages that never come), then the
        held set. Images left unmatched count in ``sync.dropped``."""
        out = self._complete(self.sync.flush())
        return out + self._release_held()

    def _release_held(self):
        if self._held is None:
            return []
        held, self._held = self._held, None
        return [self._assemble(held)]

    def reset(self, stamp_ns=None):
        """Forget pending messages: time jumped back, to the image stamped ``stamp_ns``.
        Camera info, depth and pose that already belong to the new timeline (stamped up to
        half a second after that image) are kept: a bag loop's first camera info and depth
        arrive before its first image, and a camera info sent once would otherwise be lost
        for the whole loop. ``stamp_ns`` None forgets everything."""
        self.sync.reset()
        for cache in self._caches.values():
            if stamp_ns is None:
                cache.clear()
            else:
                cache.drop_after(stamp_ns + AUX_LIVE_NS // 2)
        self._held = None
        self._start_ns = stamp_ns

    @property
    def held(self):
        """True while a complete set waits for its auxiliary inputs."""
        return self._held is not None

    def queue_sizes(self):
        """What is buffered now: ``sync`` (camera -> images waiting in the synchroniser),
        ``held`` (0 or 1 complete set) and ``cached`` (camera info / depth / pose messages
        kept for nearest-stamp lookup). All bounded by construction."""
        return {'sync': self.sync.pending(), 'held': int(self._held is not None),
                'cached': sum(len(c) for c in self._caches.values())}

    # -- internals ----------------------------------------------------------------------------

    def _problem(self, camera, kind, category, text):
        self._report(Problem(camera, kind, self.params.topic(camera, kind), category, text))

    def _complete(self, sets):
        out = []
        for s in sets:
            if self._held is not None:
                out.append(self._assemble(self._held))  # a newer set exists: wait no longer
            self._held = s
            out.extend(self._release(force=False))
        return out

    def _waiting(self, s):
        for cam in self.cameras:
            stamp = s[cam][0]
            for kind in AUX_KINDS:
                if kind not in self.kinds:
                    continue
                latest = self._caches[cam, kind].latest()
                if latest is None:
                    # Never heard from: an RGB camera, or a driver whose depth starts a little
                    # after its colour. Waited for only in the first second, so the first
                    # sets are not taken without their depth.
                    if stamp - self._start_ns < AUX_LIVE_NS:
                        return True
                    continue
                last = latest[0]
                # Live (recent) and not yet at the image stamp: its match may still come.
                if stamp - AUX_LIVE_NS <= last < stamp:
                    return True
        return False

    def _release(self, force):
        if self._held is None or (not force and self._waiting(self._held)):
            return []
        return self._release_held()

    def _assemble(self, s):
        slop = self.params.slop_ns
        cams = []
        for cam in self.cameras:
            stamp, image = s[cam]
            ci = CameraInput(cam, stamp, image)
            if 'camera_info' in self.kinds:
                cache = self._caches[cam, 'camera_info']
                ci.camera_info = cache.nearest(stamp, slop)
                if ci.camera_info is None and cache.latest() is not None:
                    # Intrinsics rarely change: a driver publishing camera info slower than
                    # images (or only once) is still calibrated.
                    ci.camera_info = cache.latest()[1]
            if 'depth' in self.kinds:
                ci.depth = self._caches[cam, 'depth'].nearest(stamp, slop)
            if 'pose' in self.kinds:
                pose = self._caches[cam, 'pose'].nearest(stamp, slop)
                if pose is not None:
                    ci.cam_to_world = self._pose_matrix(cam, pose)
                    if ci.cam_to_world is not None:
                        ci.pose_source = 'topic'
            if ci.cam_to_world is None:
                ci.cam_to_world = self.params.cam_to_world(cam)
                if ci.cam_to_world is not None:
                    ci.pose_source = 'extrinsics'
            cams.append(ci)
        self.sets += 1
        return InputSet(cams[0].stamp_ns, cams)

    def _pose_matrix(self, cam, msg):
        frame = getattr(getattr(msg, 'header', None), 'frame_id', '')
        if frame and frame.lstrip('/') != self.params.world_frame.lstrip('/'):
            self._problem(cam, 'pose', 'frame',
                          f'pose is in frame {frame!r}, expected world_frame '
                          f'{self.params.world_frame!r}; pose ignored')
            return None
        try:
            T = msg_adapters.pose_to_matrix(msg)
        except (MessageFormatError, ValueError) as exc:
            self._problem(cam, 'pose', 'pose', f'{exc}; pose ignored')
            return None
        if not np.all(np.isfinite(T)):
            self._problem(cam, 'pose', 'pose', 'pose has NaN/Inf values; pose ignored')
            return None
        return T


# -- processing -------------------------------------------------------------------------------
