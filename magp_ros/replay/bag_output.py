"""Writing the replay's output bag (rosbag2 mcap), never under its final name until complete."""

import pathlib
import queue
import shutil
import threading
from collections import Counter


from magp_ros.replay.bag_input import _jazzy


INCOMPLETE_SUFFIX = '.incomplete'
QUEUE_MESSAGES = 64  # output messages waiting for the writer thread (a few sets)

class OutputExists(Exception):
    """OUTPUT exists and --overwrite was not given."""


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
