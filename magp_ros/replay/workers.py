"""`Pipeline.process` in worker processes, for the offline replay: sets side by side, in order.

A recorded bag has its sets in hand, so they need not wait for each other as the live node's
do. On 2 cores one process with one model thread runs about 16-19 Reconstructor calls a
second (2x640x480 RGB-D); two such processes run 28-33 together, where a second model thread
in one process stalls on the OpenMP team (see `pipeline.default_threads`). The workers run
the same `Pipeline` on the same `InputSet`s as the node; only the set-to-outputs step moves.

Workers are spawned, not forked: a fork of a process that has run torch inherits its thread
pools without their threads. Messages cross as CDR bytes (a bag's message classes are made at
run time and do not pickle); both sides use the same typestore. Input messages go as the bytes
the bag held where it holds Jazzy's CDR (`remember`), outputs as the bytes the worker made,
written as they are; neither is serialised twice.
"""
from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time
import weakref
from concurrent.futures.process import BrokenProcessPool  # noqa: F401 - for callers

# Fewer sets than this: one process. Starting the workers costs ~2 s of wall time more than
# loading the model in-process, and they save ~25 ms a set (2x640x480 RGB-D).
MIN_SETS = 150

_pipeline = None    # this worker's Pipeline
_ts = None          # and its typestore
_init_error = None  # why they could not be made (raised by every task, so the parent sees it)


def auto_jobs(device, n_sets, cores=None):
    """Processes for `--jobs 0`: 2 on a CPU with 2+ cores for a bag of MIN_SETS sets or more,
    else 1 (one GPU is best fed by one process)."""
    cores = cores or os.cpu_count() or 1
    if not str(device).startswith('cpu') or cores < 2 or n_sets < MIN_SETS:
        return 1
    return 2


def worker_threads(num_threads, jobs, cores=None):
    """Model threads per worker: `num_threads` if set, else the cores but one shared out (at
    least one each)."""
    if num_threads > 0:
        return num_threads
    cores = cores or os.cpu_count() or 1
    return max(1, (cores - 1) // jobs)


def _to_wire(ts, msg):
    return None if msg is None else (msg.__msgtype__, bytes(ts.serialize_cdr(msg, msg.__msgtype__)))


def _from_wire(ts, wire):
    return None if wire is None else ts.deserialize_cdr(wire[1], wire[0])


def _map_set(input_set, f):
    return dataclasses.replace(input_set, cameras=[
        dataclasses.replace(c, image=f(c.image), camera_info=f(c.camera_info), depth=f(c.depth))
        for c in input_set.cameras])


def _exit_with(parent):
    # a parent killed outright (SIGKILL) cannot stop its workers: they would wait for work
    # forever, holding their memory; the parent's end is seen as a new parent process id
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)


def _init(params, typestore_factory, parent):
    # Ctrl-C reaches the whole process group: the parent handles it and stops the workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_exit_with, args=(parent,), daemon=True).start()
    global _pipeline, _ts, _init_error
    # the cores are shared out between processes already; OpenCV's own pool would add threads
    # that spin waiting for work (2 workers, 2 cores: 12.3 -> 13.9 sets/s, mean of 2 runs each)
    import cv2
    cv2.setNumThreads(1)
    from magp_ros.pipeline import Pipeline, make_reconstructor
    try:
        _ts = typestore_factory()
        _pipeline = Pipeline(make_reconstructor(params), params, _ts)
    except Exception as exc:  # noqa: BLE001 - e.g. a weights file missing: the parent reports it
        _init_error = exc


def _ready(delay):
    if _init_error is not None:
        raise _init_error
    time.sleep(delay)        # long enough that each worker takes one of these
    return _pipeline.rec.input_size


def _process(wired_set):
    if _init_error is not None:
        raise _init_error
    result = _pipeline.process(_map_set(wired_set, lambda w: _from_wire(_ts, w)))
    result[:] = [(topic, _to_wire(_ts, msg)) for topic, msg in result]
    return result


def _stop_workers(executor, timeout):
    # Kill the workers; once none is left, close this process's end of the result pipe. A
    # worker killed while it writes a result leaves part of a message in that pipe, and the
    # executor's manager thread waits for the rest forever; this process holds the pipe's write
    # end too, so closing it ends the read with EOF: the manager marks the pool broken (every
    # pending future raises BrokenProcessPool) and its thread exits.
    procs = list((getattr(executor, '_processes', None) or {}).values())
    for p in procs:
        if p.is_alive():
            p.kill()
    for p in procs:
        p.join(timeout)
    writer = getattr(getattr(executor, '_result_queue', None), '_writer', None)
    if writer is not None and not any(p.is_alive() for p in procs):
        writer.close()


def _exitcode(process, timeout=1.0):
    """`process.exitcode`, waiting up to `timeout` s for the code of a process already dead.
    Two threads reaping one child race: the executor's manager joins its workers, and the
    thread whose waitpid loses sees no child and reads None until the winner records the code."""
    deadline = time.monotonic() + timeout
    while True:
        code = process.exitcode
        if code is not None or time.monotonic() > deadline:
            return code
        try:
            if not multiprocessing.connection.wait([process.sentinel], 0):
                return None     # still running
        except (OSError, ValueError):   # closed: nothing more to learn
            return None
        time.sleep(0.01)


def kill(executor, timeout=10.0):
    """Stop a ProcessPoolExecutor's workers now, so that the interpreter can still exit (Python's
    exit joins the manager thread; a replay interrupted with Ctrl-C hung there in CI)."""
    _stop_workers(executor, timeout)
    executor.shutdown(wait=False, cancel_futures=True)


class DeathWatch:
    """Breaks `executor` as soon as one of its workers dies on its own (killed, out of memory).

    The executor sees most deaths itself, but not one while the worker writes a result: the
    manager thread then waits for the rest of the message, the next worker to write waits for
    the queue's lock that the dead one held, and every future waits forever (a replay whose
    worker was killed hung so in CI). Stopping the other workers ends that wait; their futures
    raise BrokenProcessPool as they do for the deaths the executor sees. `stop()` before the
    workers are meant to exit."""

    def __init__(self, executor, interval=0.2):
        self._ex = executor
        self._lock = threading.Lock()
        self._stopped = False
        self._seen = {}     # pid -> Process: the executor may drop a dead one from its own table
        self._dead = None   # exit codes of the workers found dead, before any were stopped
        threading.Thread(target=self._run, args=(interval,), name='magp_workers_watch',
                         daemon=True).start()

    def _run(self, interval):
        while True:
            time.sleep(interval)
            with self._lock:    # stop() waits for a check in progress, so no race with it
                if self._stopped:
                    return
                procs = getattr(self._ex, '_processes', None)
                if procs is None:           # shut down
                    return
                self._seen.update(list(procs.items()))
                dead = [p.exitcode for p in list(procs.values()) if p.exitcode is not None]
                if dead:
                    self._dead = dead       # before the others are killed here
                    _stop_workers(self._ex, 10.0)
                    return

    def stop(self):
        with self._lock:
            self._stopped = True

    def cause(self):
        """How the workers that died went, in words ('killed by SIGKILL', 'exit status 1'), or
        '' when none is known to have. Those this watch found dead, if it found them first;
        else any: workers the executor stopped after another's death end by SIGTERM, named
        only when nothing else is."""
        codes = [c for c in (self._dead if self._dead is not None else
                             [_exitcode(p) for p in list(self._seen.values())])
                 if c not in (None, 0)]
        first = [c for c in codes if c != -signal.SIGTERM] or codes
        if not first:
            return ''
        c = first[0]
        if c < 0:
            try:
                return f'killed by {signal.Signals(-c).name}'
            except ValueError:
                return f'killed by signal {-c}'
        return f'exit status {c}'


class PipelinePool:
    """`jobs` worker processes, each with its own `Pipeline` (rosbags messages out).
    `submit(input_set)` returns a future of `Pipeline.process`'s result (a `PipelineResult`,
    or it raises `SkippedSet`); futures are meant to be collected in submission order.
    `wait_ready()` returns the model's input size once every worker has loaded it, or raises
    what stopped a worker from loading it."""

    def __init__(self, params, jobs, typestore_factory):
        threads = worker_threads(params.num_threads, jobs)
        params = dataclasses.replace(params, num_threads=threads)
        self.jobs = jobs
        self.threads = threads
        self._ex = concurrent.futures.ProcessPoolExecutor(
            max_workers=jobs, mp_context=multiprocessing.get_context('spawn'),
            initializer=_init, initargs=(params, typestore_factory, os.getpid()))
        self._ready = [self._ex.submit(_ready, 0.3) for _ in range(jobs)]
        self._watch = DeathWatch(self._ex)
        self.ts = typestore_factory()
        self._cdr = {}   # id(message) -> (msgtype, CDR bytes) while the message lives

    def wait_ready(self):
        return [f.result() for f in self._ready][0]

    def remember(self, msg, cdr):
        """`cdr`: `msg`'s bytes as read, in this typestore's CDR; `submit` sends them instead
        of serialising `msg` again (~3 ms a 2x640x480 RGB-D set). Forgotten with `msg`."""
        key = id(msg)
        self._cdr[key] = (msg.__msgtype__, bytes(cdr))
        weakref.finalize(msg, self._cdr.pop, key, None)

    def _wire(self, msg):
        # None (a camera without depth) is never remembered; _to_wire passes it on
        return self._cdr.get(id(msg)) or _to_wire(self.ts, msg)

    def submit(self, input_set):
        return self._ex.submit(_process, _map_set(input_set, self._wire))

    @staticmethod
    def wire(result):
        """(topic, msgtype, cdr) of each message of a worker's result, to write as they are."""
        return [(topic, w[0], w[1]) for topic, w in result]

    def messages(self, result):
        """A worker's result with its messages as this process's message objects (for
        --eval and --preview; writing needs only `wire`)."""
        result[:] = [(topic, _from_wire(self.ts, w)) for topic, w in result]
        return result

    def death_cause(self):
        """`DeathWatch.cause` of this pool's workers."""
        return self._watch.cause()

    def close(self, cancel=False):
        """Finish: wait for the workers to exit. `cancel`: the run ended early (interrupted,
        failed, a worker died), so the workers are killed instead; their results would be
        discarded, and a pool that lost a worker is not waited on."""
        self._watch.stop()
        if cancel:
            kill(self._ex)
        else:
            self._ex.shutdown(wait=True)


class InOrder:
    """Futures in flight, at most `limit`, handed back oldest first (outputs keep the bag's
    order and memory stays bounded)."""

    def __init__(self, limit):
        self.limit = limit
        self._q = collections.deque()

    def __len__(self):
        return len(self._q)

    def push(self, item, future):
        self._q.append((item, future))

    def full(self):
        return len(self._q) >= self.limit

    def pop(self):
        """(item, result, exception) of the oldest future, waiting for it."""
        item, fut = self._q.popleft()
        try:
            return item, fut.result(), None
        except Exception as exc:  # noqa: BLE001 - the caller decides (SkippedSet or raise)
            return item, None, exc
