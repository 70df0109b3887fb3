"""Reading what can be read of a damaged mcap file (truncated, corrupt chunks)."""

import heapq
import pathlib
from collections import Counter


from magp_ros.replay.bag_input import NS


# Salvaged mcap files are read in file order; writers may group messages (ours group by topic
# within 1 s windows), so messages are re-ordered over this much receive time.
SALVAGE_REORDER_NS = 3 * NS


class McapSalvage:
    """Reads an mcap file record by record, for files whose footer, summary or index is
    missing or damaged (a recording cut short): every intact chunk and message is used."""

    def __init__(self, path, damage, typestore=None):
        from rosbags.typesys import Stores, get_typestore
        self.path = pathlib.Path(path)
        self.damage = damage
        self._reported = set(damage)
        self.typestore = typestore or get_typestore(Stores.EMPTY)
        self._own_types = typestore is None
        self.channels = {}   # channel id -> (topic, msgtype)
        self.topics = {}
        self.counts = Counter()
        self.start_ns, self.end_ns = 0, 0
        lo, hi = None, None
        for kind, rec in self._records():
            if kind == 'message' and rec.channel_id in self.channels:
                topic = self.channels[rec.channel_id][0]
                self.counts[topic] += 1
                lo = rec.log_time if lo is None else min(lo, rec.log_time)
                hi = rec.log_time if hi is None else max(hi, rec.log_time)
        if lo is not None:
            self.start_ns, self.end_ns = lo, hi + 1

    def _damaged(self, text):
        if text not in self._reported:
            self._reported.add(text)
            self.damage.append(text)

    def _schema(self, rec):
        if not self._own_types or not rec.data:
            return
        from rosbags.typesys import get_types_from_idl, get_types_from_msg
        try:
            text = rec.data.decode()
            if rec.encoding == 'ros2msg':
                self.typestore.register(get_types_from_msg(text, rec.name))
            elif rec.encoding == 'ros2idl':
                self.typestore.register(get_types_from_idl(text))
        except Exception as exc:  # noqa: BLE001 - a bad schema only loses its topics
            self._damaged(f'{self.path.name}: schema {rec.name!r} unusable: {exc}')

    def _records(self):
        from mcap.exceptions import EndOfFile
        from mcap.records import Channel, Chunk, Message, Schema
        from mcap.stream_reader import StreamReader, breakup_chunk
        schemas = {}
        with open(self.path, 'rb') as f:
            records = StreamReader(f, emit_chunks=True, record_size_limit=1 << 31).records
            while True:
                offset = f.tell()
                try:
                    rec = next(records)
                except StopIteration:
                    return
                except EndOfFile:
                    self._damaged(f'{self.path.name}: ends inside a record near byte {offset} '
                                  '(truncated file); everything before it was read')
                    return
                except Exception as exc:  # noqa: BLE001 - unreadable from here on
                    self._damaged(f'{self.path.name}: unreadable near byte {offset}: {exc}; '
                                  'everything before it was read')
                    return
                inner = [rec]
                if isinstance(rec, Chunk):
                    try:
                        inner = breakup_chunk(rec, validate_crc=True)
                    except Exception as exc:  # noqa: BLE001 - skip this chunk only
                        self._damaged(f'{self.path.name}: chunk near byte {offset} '
                                      f'({rec.message_start_time}..{rec.message_end_time} ns) '
                                      f'is damaged ({exc}); its messages are lost')
                        continue
                for r in inner:
                    if isinstance(r, Schema):
                        if r.id not in schemas:
                            schemas[r.id] = r
                            self._schema(r)
                    elif isinstance(r, Channel):
                        if r.id not in self.channels and r.schema_id in schemas:
                            msgtype = schemas[r.schema_id].name
                            self.channels[r.id] = (r.topic, msgtype)
                            self.topics[r.topic] = msgtype
                        yield 'channel', r
                    elif isinstance(r, Message):
                        yield 'message', r

    def messages(self, wanted, start_ns, stop_ns):
        heap, seq, horizon = [], 0, None
        for kind, rec in self._records():
            if kind != 'message' or rec.channel_id not in self.channels:
                continue
            topic, msgtype = self.channels[rec.channel_id]
            t = rec.log_time
            if (wanted is not None and topic not in wanted) or (
                    start_ns is not None and t < start_ns) or (stop_ns is not None and t >= stop_ns):
                continue
            heapq.heappush(heap, (t, seq, topic, msgtype, rec.data))
            seq += 1
            horizon = t if horizon is None else max(horizon, t)
            while heap and heap[0][0] < horizon - SALVAGE_REORDER_NS:
                t0, _, tp, mt, data = heapq.heappop(heap)
                yield tp, mt, t0, data
        while heap:
            t0, _, tp, mt, data = heapq.heappop(heap)
            yield tp, mt, t0, data
