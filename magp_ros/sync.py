"""Approximate-time synchronisation of camera streams, in pure Python (no rclpy).

`ApproximateTimeSynchronizer` follows the algorithm of the C++ message_filters
``sync_policies::ApproximateTime`` policy (ROS 1 and ROS 2), which is the reference for its
semantics, not the simpler Python ``message_filters.ApproximateTimeSynchronizer`` (that one
emits the first combination within slop around the newest message, so sets are neither
guaranteed to be in time order nor to have the smallest span). Semantics:

* Each message is used in at most one set; every set holds exactly one message per key.
* Sets come out in time order (per key, stamps strictly increase from set to set).
* Among the sets that the policy can form, it picks the one with the smallest span
  (latest minus earliest stamp), with the policy's ``age_penalty`` favouring earlier sets.
  Messages skipped over by a chosen set are discarded (counted in `dropped`).
* The span of a set never exceeds ``slop_ns`` (the C++ ``max_interval_duration``; a span of
  exactly ``slop_ns`` is accepted).
* A set is emitted once it is provably optimal: the pivot (the key whose message ends the
  candidate set) must see its next message, or the other keys must move past the pivot stamp.
  Usually that means a set comes out when the next frame arrives. ``min_period_ns`` (the
  C++ ``setInterMessageLowerBound``) lets it come out as soon as the last message of the set
  arrives, if the streams really never send two messages closer together than that.
* ``queue_size`` messages are kept per key (pending plus those held by the current candidate
  search); the next one drops the oldest, and that key is not used as pivot until the other
  keys have caught up (as in the C++ policy).
* One key: every message is passed through at once, as a set of one.

Stamps must not go backwards within a key. The C++ policy accepts such a message and only
warns once, after which its sets may be wrong. Here `add` leaves the synchroniser untouched
and raises instead:

* `OutOfOrderError` for a stamp older than the last one on that key by at most
  ``jump_tolerance_ns`` (reordered delivery): the message is discarded and counted in
  `dropped`; carry on.
* `TimeJumpError` for a stamp older by more than that (bag loop, simulated clock reset):
  nothing is counted; call `reset` and add the message again::

      try:
          sets = sync.add(key, stamp_ns, msg)
      except TimeJumpError as exc:
          logger.warning(str(exc), throttle_duration_sec=5.0)
          sync.reset()
          sets = sync.add(key, stamp_ns, msg)
      except OutOfOrderError as exc:
          logger.warning(str(exc), throttle_duration_sec=5.0)
          sets = []

Both derive from `StampOrderError` (a `ValueError`) and carry ``key``, ``stamp_ns`` and
``last_ns``.

Neither class locks: call them from one thread (or hold a lock), e.g. the executor's.

`NearestCache` keeps the recent messages of a secondary stream (camera info, depth, poses)
to attach to a set by nearest stamp.
"""

from collections import deque
import operator

__all__ = [
    'ApproximateTimeSynchronizer',
    'NearestCache',
    'OutOfOrderError',
    'StampOrderError',
    'TimeJumpError',
    'detect_time_jump',
]

DEFAULT_JUMP_TOLERANCE_NS = 1_000_000_000


class StampOrderError(ValueError):
    """A stamp older than the last one seen on its key."""

    def __init__(self, key, stamp_ns, last_ns, message):
        super().__init__(message)
        self.key = key
        self.stamp_ns = stamp_ns
        self.last_ns = last_ns


class OutOfOrderError(StampOrderError):
    """A stamp slightly older than the last one on its key; the message was discarded."""

    def __init__(self, key, stamp_ns, last_ns):
        super().__init__(
            key, stamp_ns, last_ns,
            f"'{key}': stamp {_fmt_ns(stamp_ns)} is {_fmt_ns(last_ns - stamp_ns)} older than "
            f'the previous one ({_fmt_ns(last_ns)}); message arrived out of order and was '
            'dropped')


class TimeJumpError(StampOrderError):
    """A stamp far older than the last one on its key: time jumped back; call reset()."""

    def __init__(self, key, stamp_ns, last_ns):
        super().__init__(
            key, stamp_ns, last_ns,
            f"'{key}': time jumped back by {_fmt_ns(last_ns - stamp_ns)} (stamp "
            f'{_fmt_ns(stamp_ns)} after {_fmt_ns(last_ns)}; bag loop or clock reset?); '
            'reset the synchroniser and add the message again')


def _fmt_ns(ns):
    return f'{ns / 1e9:.9f} s'


def _as_ns(value, name):
    try:
        return operator.index(value)
    except TypeError:
        raise TypeError(f'{name} must be an integer number of nanoseconds, got '
                        f'{type(value).__name__} {value!r}') from None


def detect_time_jump(prev_ns, new_ns, tolerance_ns=DEFAULT_JUMP_TOLERANCE_NS):
    """Return True if ``new_ns`` went back from ``prev_ns`` by more than ``tolerance_ns``.

    ``prev_ns`` may be None (nothing seen yet), which is never a jump.
    """
    if prev_ns is None:
        return False
    return prev_ns - new_ns > tolerance_ns


class ApproximateTimeSynchronizer:
    """Group messages of several keys (topics) into sets of nearby stamps.

    :param keys: one name per input stream, e.g. camera names; sets are dicts keyed by them.
    :param slop_ns: the largest allowed span of a set, in nanoseconds.
    :param queue_size: messages kept per key while waiting for a set (at least 2 advised).
    :param age_penalty: the C++ policy's bias towards earlier sets (default 0.1, as there).
    :param min_period_ns: optional lower bound on the stamp gap between two consecutive
        messages of a key: one int for all keys or a dict key -> int. Lets sets be emitted
        without waiting for the next message. Too large a bound gives suboptimal sets.
    :param jump_tolerance_ns: how far a stamp may go back within a key before `add` raises
        `TimeJumpError` rather than `OutOfOrderError`.

    Counters (plain attributes, for diagnostics): ``dropped`` (messages discarded without
    being used: skipped over, beyond slop, queue overflow, out of order, or pending at
    `reset`), ``dropped_per_key``, ``out_of_order`` (per-key count of `OutOfOrderError`),
    ``emitted`` (sets returned).
    """

    def __init__(self, keys, slop_ns, queue_size=10, *, age_penalty=0.1, min_period_ns=None,
                 jump_tolerance_ns=DEFAULT_JUMP_TOLERANCE_NS):
        keys = list(keys)
        if not keys:
            raise ValueError('ApproximateTimeSynchronizer needs at least one key')
        if len(set(keys)) != len(keys):
            raise ValueError(f'keys must be unique, got {keys}')
        slop_ns = _as_ns(slop_ns, 'slop_ns')
        if slop_ns < 0:
            raise ValueError(f'slop_ns must be >= 0, got {slop_ns}')
        queue_size = _as_ns(queue_size, 'queue_size')
        if queue_size < 1:
            raise ValueError(f'queue_size must be >= 1, got {queue_size}')
        if not age_penalty >= 0.0:
            raise ValueError(f'age_penalty must be >= 0, got {age_penalty}')
        jump_tolerance_ns = _as_ns(jump_tolerance_ns, 'jump_tolerance_ns')
        if jump_tolerance_ns < 0:
            raise ValueError(f'jump_tolerance_ns must be >= 0, got {jump_tolerance_ns}')
        if min_period_ns is None:
            periods = [0] * len(keys)
        elif isinstance(min_period_ns, dict):
            unknown = set(min_period_ns) - set(keys)
            if unknown:
                raise ValueError(f'min_period_ns names unknown keys {sorted(unknown)}; '
                                 f'keys are {keys}')
            periods = [_as_ns(min_period_ns.get(k, 0), f'min_period_ns[{k!r}]') for k in keys]
        else:
            periods = [_as_ns(min_period_ns, 'min_period_ns')] * len(keys)
        if any(p < 0 for p in periods):
            raise ValueError(f'min_period_ns must be >= 0, got {min_period_ns}')

        self.keys = keys
        self.slop_ns = slop_ns
        self.queue_size = queue_size
        self.age_penalty = float(age_penalty)
        self.jump_tolerance_ns = jump_tolerance_ns
        self._index = {k: i for i, k in enumerate(keys)}
        self._min_period = periods
        self._n = len(keys)
        self.dropped = 0
        self.dropped_per_key = {k: 0 for k in keys}
        self.out_of_order = {k: 0 for k in keys}
        self.emitted = 0
        self._clear()

    # -- public -------------------------------------------------------------------------------

    def add(self, key, stamp_ns, msg):
        """Add one message; return the sets it completes (a list, in time order).

        Each set is a dict mapping every key to ``(stamp_ns, msg)``. Raises `ValueError` for
        an unknown key, `OutOfOrderError` / `TimeJumpError` for a stamp going back.
        """
        i = self._index.get(key)
        if i is None:
            raise ValueError(f'unknown key {key!r}; this synchroniser has keys {self.keys}')
        stamp_ns = _as_ns(stamp_ns, 'stamp_ns')
        last = self._last_stamp[i]
        if last is not None and stamp_ns < last:
            if detect_time_jump(last, stamp_ns, self.jump_tolerance_ns):
                raise TimeJumpError(key, stamp_ns, last)
            self.out_of_order[key] += 1
            self._count_drop(i)
            raise OutOfOrderError(key, stamp_ns, last)
        self._last_stamp[i] = stamp_ns

        out = []
        queue = self._queues[i]
        queue.append((stamp_ns, msg))
        # A deque that was already non-empty cannot complete anything: process() always runs
        # until some deque is empty.
        if len(queue) == 1 and all(self._queues):
            self._process(out)
        if len(queue) + len(self._past[i]) > self.queue_size:
            # Abandon the candidate search, drop the oldest message of this key, start over.
            for j in range(self._n):
                self._recover(j, len(self._past[j]))
            queue.popleft()
            self._count_drop(i)
            self._has_dropped[i] = True
            if self._pivot is not None:
                self._candidate = None
                self._pivot = None
                self._process(out)
        return out

    def flush(self):
        """End of stream: return the sets still derivable from what is queued, then forget it.

        Live, a candidate set waits for the next message to prove no better one can come; at
        the end of a bag nothing more comes, so the best candidate is final. Messages left
        over count as dropped; stamps are forgotten, as after `reset`.
        """
        out = []
        while True:
            if self._candidate is not None:
                self._publish(out)
            elif all(self._queues):
                self._process(out)
                if self._candidate is None and not all(self._queues):
                    break
            else:
                break
        self.reset()
        return out

    def reset(self):
        """Forget all messages and stamps (after time jumped back).

        Messages still pending count as dropped.
        """
        for i in range(self._n):
            for _ in range(len(self._queues[i]) + len(self._past[i])):
                self._count_drop(i)
        self._clear()

    def pending(self):
        """Messages waiting per key: dict key -> count."""
        return {k: len(self._queues[i]) + len(self._past[i]) for k, i in self._index.items()}

    def last_stamp(self, key):
        """The newest stamp accepted on ``key`` since the last reset, or None."""
        return self._last_stamp[self._index[key]]

    # -- the C++ policy's search ----------------------------------------------------------------

    def _clear(self):
        # _queues: messages not yet looked at by the candidate search; _past: messages the
        # search moved past, recoverable if the search is abandoned.
        self._queues = [deque() for _ in range(self._n)]
        self._past = [[] for _ in range(self._n)]
        self._has_dropped = [False] * self._n
        self._last_stamp = [None] * self._n
        self._candidate = None
        self._cand_start = 0
        self._cand_end = 0
        self._pivot = None
        self._pivot_time = 0

    def _count_drop(self, i):
        self.dropped += 1
        self.dropped_per_key[self.keys[i]] += 1

    @staticmethod
    def _boundaries(times):
        # Ties: the end is the last key with the latest stamp, the start the first key with
        # the earliest one (as the C++ policy), which decides the pivot.
        end_i = start_i = 0
        for j in range(1, len(times)):
            if times[j] >= times[end_i]:
                end_i = j
            if times[j] < times[start_i]:
                start_i = j
        return start_i, end_i

    def _penalised(self, end_t):
        return (end_t - self._cand_end) * (1.0 + self.age_penalty)

    def _process(self, out):
        queues = self._queues
        while all(queues):
            heads = [q[0][0] for q in queues]
            start_i, end_i = self._boundaries(heads)
            start_t, end_t = heads[start_i], heads[end_i]
            for j in range(self._n):
                if j != end_i:
                    # No message dropped on j could have beaten the ones we have now.
                    self._has_dropped[j] = False
            if self._pivot is None:
                if end_t - start_t > self.slop_ns or self._has_dropped[end_i]:
                    # Too wide, or the would-be pivot lost messages: the start is unusable.
                    queues[start_i].popleft()
                    self._count_drop(start_i)
                    continue
                self._make_candidate(start_t, end_t)
                self._pivot = end_i
                self._pivot_time = end_t
            elif self._penalised(end_t) < start_t - self._cand_start:
                self._make_candidate(start_t, end_t)  # a better candidate, same pivot
            self._past[start_i].append(queues[start_i].popleft())

            if start_i == self._pivot:
                # Every candidate for this pivot has been seen.
                self._publish(out)
            elif self._penalised(end_t) >= self._pivot_time - self._cand_start:
                # Any later candidate spans [pivot_time, end_t], already worse.
                self._publish(out)
            elif not all(queues):
                self._virtual_search(out)

    def _virtual_search(self, out):
        # Assume each empty key's next message comes as early as it can (not before the pivot
        # and not before its last one plus min_period) and see if the candidate is still best.
        moves = [0] * self._n
        while True:
            times = []
            for j in range(self._n):
                if self._queues[j]:
                    times.append(self._queues[j][0][0])
                else:
                    bound = self._past[j][-1][0] + self._min_period[j]
                    times.append(max(bound, self._pivot_time))
            start_i, end_i = self._boundaries(times)
            if self._penalised(times[end_i]) >= self._pivot_time - self._cand_start:
                self._publish(out)  # also undoes the virtual moves
                return
            if self._penalised(times[end_i]) < times[start_i] - self._cand_start:
                for j in range(self._n):  # cannot prove optimality yet: undo
                    self._recover(j, moves[j])
                return
            # start_i is a non-empty key with a stamp before the pivot here (C++ invariant).
            self._past[start_i].append(self._queues[start_i].popleft())
            moves[start_i] += 1

    def _make_candidate(self, start_t, end_t):
        self._candidate = [q[0] for q in self._queues]
        for j, past in enumerate(self._past):
            # Messages the search moved past before this candidate can never be used.
            for _ in past:
                self._count_drop(j)
            past.clear()
        self._cand_start = start_t
        self._cand_end = end_t

    def _recover(self, j, count):
        past, queue = self._past[j], self._queues[j]
        for _ in range(count):
            queue.appendleft(past.pop())

    def _publish(self, out):
        out.append({k: self._candidate[i] for k, i in self._index.items()})
        self.emitted += 1
        self._candidate = None
        self._pivot = None
        for j in range(self._n):
            # The front of each key is now its candidate message: consume it.
            self._recover(j, len(self._past[j]))
            self._queues[j].popleft()


class NearestCache:
    """The last ``maxlen`` messages of a stream, looked up by nearest stamp.

    Eviction is by arrival order, so after a time jump back the new (older-stamped) messages
    are kept, not the stale ones. Stamps are int nanoseconds.
    """

    def __init__(self, maxlen=30):
        maxlen = _as_ns(maxlen, 'maxlen')
        if maxlen < 1:
            raise ValueError(f'maxlen must be >= 1, got {maxlen}')
        self.maxlen = maxlen
        self._items = deque(maxlen=maxlen)
        self._latest = None

    def add(self, stamp_ns, msg):
        stamp_ns = _as_ns(stamp_ns, 'stamp_ns')
        self._items.append((stamp_ns, msg))
        self._latest = (stamp_ns, msg)

    def nearest(self, stamp_ns, slop_ns):
        """The message whose stamp is nearest ``stamp_ns`` and within ``slop_ns``, else None.

        On a tie the later stamp wins.
        """
        stamp_ns = _as_ns(stamp_ns, 'stamp_ns')
        slop_ns = _as_ns(slop_ns, 'slop_ns')
        if slop_ns < 0:
            raise ValueError(f'slop_ns must be >= 0, got {slop_ns}')
        best = None
        best_key = None
        for stamp, msg in self._items:
            dist = abs(stamp - stamp_ns)
            if dist > slop_ns:
                continue
            key = (dist, -stamp)
            if best_key is None or key < best_key:
                best, best_key = msg, key
        return best

    def latest(self):
        """``(stamp_ns, msg)`` of the most recently added message, or None."""
        return self._latest

    def clear(self):
        self._items.clear()
        self._latest = None

    def drop_after(self, stamp_ns):
        """Forget the messages stamped later than ``stamp_ns`` (a time jump back: they belong
        to the timeline that ended); the rest keep their arrival order."""
        stamp_ns = _as_ns(stamp_ns, 'stamp_ns')
        kept = [item for item in self._items if item[0] <= stamp_ns]
        self._items = deque(kept, maxlen=self.maxlen)
        self._latest = kept[-1] if kept else None

    def __len__(self):
        return len(self._items)
