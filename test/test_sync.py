"""Time-line tables for magp_ros.sync, in the style of message_filters' approximate-time tests.

A table gives, per key, the stamps (milliseconds) in arrival order; messages arrive merged by
stamp (ties in row order) unless an ``arrival`` row lists them. Expected sets are written
``"a0 b1 @a3"``: the set {a: stamp 0, b: stamp 1}, returned by the add() of a's stamp-3
message. The first ten cases are the C++ policy's own tests (test_approximate_time_policy.cpp)
with their outputs; the slop there is unlimited, here 1000 s.
"""

import random

import pytest

from magp_ros.sync import (ApproximateTimeSynchronizer, NearestCache, OutOfOrderError,
                           StampOrderError, TimeJumpError, detect_time_jump)

MS = 1_000_000
NO_SLOP_LIMIT = 1000 * 1000 * MS


def _token(key, stamp_ms):
    return f'{key}{stamp_ms:g}'


def parse_timeline(table):
    """Table text -> (keys, arrivals [(key, stamp_ms)])."""
    rows, arrival = {}, None
    for line in table.strip().splitlines():
        name, _, values = line.partition(':')
        name = name.strip()
        if name == 'arrival':
            arrival = [(tok[0], float(tok[1:])) for tok in values.split()]
        else:
            rows[name] = [float(v) for v in values.split()]
    keys = list(rows)
    if arrival is None:
        arrival = sorted(((k, s) for k in keys for s in rows[k]),
                         key=lambda ks: (ks[1], keys.index(ks[0])))
    else:
        assert sorted(arrival) == sorted((k, s) for k in keys for s in rows[k]), \
            'arrival row must list every message of the table once'
    return keys, arrival


def run_timeline(table, slop_ms=None, queue_size=10, **kwargs):
    """Feed a table to a synchroniser; return (sync, ["a0 b1 @a3", ...], arrivals)."""
    keys, arrival = parse_timeline(table)
    slop_ns = NO_SLOP_LIMIT if slop_ms is None else round(slop_ms * MS)
    sync = ApproximateTimeSynchronizer(keys, slop_ns, queue_size, **kwargs)
    emitted = []
    for key, stamp_ms in arrival:
        msg = _token(key, stamp_ms)
        for s in sync.add(key, round(stamp_ms * MS), msg):
            assert list(s) == keys
            for k, (stamp_ns, m) in s.items():
                assert m == _token(k, stamp_ns / MS), 'stamp and message must stay paired'
            emitted.append(' '.join(s[k][1] for k in keys) + ' @' + msg)
    check_invariants(sync, emitted, arrival, slop_ns)
    return sync, emitted, arrival


def check_invariants(sync, emitted, arrival, slop_ns):
    """What every run must satisfy: messages used once, sets in time order, span <= slop."""
    sets = [[(tok[0], float(tok[1:])) for tok in e.split('@')[0].split()] for e in emitted]
    used = [m for s in sets for m in s]
    assert len(used) == len(set(used)), 'a message was used twice'
    for prev, cur in zip(sets, sets[1:]):
        for (_, p), (_, c) in zip(prev, cur):
            assert c > p, f'sets out of time order: {prev} then {cur}'
    for s in sets:
        stamps = [round(t * MS) for _, t in s]
        assert max(stamps) - min(stamps) <= slop_ns
    # Every message is used, dropped or still pending: nothing is lost silently.
    assert len(used) + sync.dropped + sum(sync.pending().values()) == len(arrival)
    assert sync.emitted == len(sets)


# (name, table, expected, options)
CASES = [
    # --- the C++ policy's tests -----------------------------------------------------------
    ('exact match', """
        a: 0 3 6
        b: 0 3 6
     """, ['a0 b0 @b0', 'a3 b3 @b3', 'a6 b6 @b6'], {}),
    # A set waits until the pivot's (b's) next partner arrives to be sure it is the best.
    ('perfect match', """
        a: 0 3 6
        b: 1 4 7
     """, ['a0 b1 @a3', 'a3 b4 @a6'], {}),
    ('imperfect match: x (a2) and B (b5) are not the best partners', """
        a: 0 2 3 6
        b: 1 5 7
     """, ['a0 b1 @a2', 'a6 b5 @a6'], {}),
    ('acceleration', """
        a: 0 12 17
        b: 7 15 18
     """, ['a12 b7 @a12', 'a17 b18 @b18'], {}),
    ('queue of 1 drops messages', """
        a: 0 4 8 10 13
        b: 1 3 7 11 14
     """, ['a4 b3 @b7', 'a10 b11 @a13'], {'queue_size': 1}),
    ('queue of 2 is just enough', """
        a: 0 4 8 10 13
        b: 1 3 7 11 14
     """, ['a0 b1 @a4', 'a4 b3 @b7', 'a8 b7 @b11', 'a10 b11 @a13'], {'queue_size': 2}),
    ('long queue: a floods, b arrives late', """
        a: 0 1 2 3 4 5 6 7 8 9 10 11 12 13
        b: 3 10
        arrival: a0 a1 a2 a3 a4 a5 a6 a7 a8 b3 a9 a10 a11 a12 b10 a13
     """, ['a10 b10 @b10'], {'queue_size': 5}),
    ('double publish: one message completes two sets', """
        a: 0 3
        b: 1 3
        arrival: a0 b1 b3 a3
     """, ['a0 b1 @a3', 'a3 b3 @a3'], {}),
    ('four topics', """
        a: 0 5 8 10 13
        b: 1 6 9 14
        c: 2 6 10
        d: 3 5 11
        arrival: a0 b1 c2 d3 a5 d5 b6 c6 a8 b9 c10 d11 a10 a13 b14
     """, ['a0 b1 c2 d3 @b6', 'a5 b6 c6 d5 @a8', 'a10 b9 c10 d11 @b14'], {}),
    ('early publish', """
        a: 0 7
        b: 1
        c: 2
        d: 3
     """, ['a0 b1 c2 d3 @a7'], {}),
    # A bound of 1.5 cannot prove a set optimal early (a's next could still beat it).
    ('rate bound 1.5 on a', """
        a: 0 3 6
        b: 1 4 7
     """, ['a0 b1 @a3', 'a3 b4 @a6'], {'min_period_ns': {'a': round(1.5 * MS)}}),
    # a's next stamp is known to be >= stamp + 2, so each set is provably best at once.
    ('rate bound 2 on a emits each set as soon as it is complete', """
        a: 0 3 6
        b: 1 4 7
     """, ['a0 b1 @b1', 'a3 b4 @b4', 'a6 b7 @b7'], {'min_period_ns': {'a': 2 * MS}}),

    # {a14.6 b5 c10} spans 9.6 < 10, but the age penalty (0.1) keeps the earlier set.
    ('age penalty favours the earlier set', """
        a: 0 14.6
        b: 5 30
        c: 10
     """, ['a0 b5 c10 @b30'], {}),
    ('without age penalty the smallest span wins', """
        a: 0 14.6
        b: 5 30
        c: 10
     """, ['a14.6 b5 c10 @b30'], {'age_penalty': 0.0}),

    # --- cameras: slop, jitter, gaps --------------------------------------------------------
    ('jitter within slop, 30 Hz', """
        a: 0 34 66 101 133
        b: 2 31 69 99 136
     """, ['a0 b2 @a34', 'a34 b31 @b69', 'a66 b69 @a101', 'a101 b99 @b136'],
     {'slop_ms': 10}),
    ('jitter within slop, min_period emits without waiting', """
        a: 0 34 66 101 133
        b: 2 31 69 99 136
     """, ['a0 b2 @b2', 'a34 b31 @a34', 'a66 b69 @b69', 'a101 b99 @a101', 'a133 b136 @b136'],
     {'slop_ms': 10, 'min_period_ns': 25 * MS}),
    ('b misses a frame: a66 is not paired with b33 or b100 (beyond slop)', """
        a: 0 33 66 100 133
        b: 1 34 101 134
     """, ['a0 b1 @a33', 'a33 b34 @a66', 'a100 b101 @a133'], {'slop_ms': 10}),
    ('span equal to the slop is accepted, beyond it not', """
        a: 0 100 200 300
        b: 10 111 210
     """, ['a0 b10 @a100', 'a200 b210 @a300'], {'slop_ms': 10}),
    ('slop 0 is exact-time synchronisation', """
        a: 0 33 66 100
        b: 0 34 66 100
     """, ['a0 b0 @b0', 'a66 b66 @b66', 'a100 b100 @b100'], {'slop_ms': 0}),
    ('three cameras, one lagging by 5 ms', """
        a: 0 33 66 99
        b: 1 34 67 100
        c: 5 38 71 104
     """, ['a0 b1 c5 @a33', 'a33 b34 c38 @a66', 'a66 b67 c71 @a99'], {'slop_ms': 10}),
    ('three cameras, c drops one: no partial sets, no stale partners', """
        a: 0 33 66 99
        b: 1 34 67 100
        c: 2 68 101
     """, ['a0 b1 c2 @a33', 'a66 b67 c68 @a99'], {'slop_ms': 10}),
    ('queue overflow: b silent, a keeps its newest 3, b10 finds a10 gone', """
        a: 0 10 20 30 40 50
        b: 10 50
        arrival: a0 a10 a20 a30 a40 b10 a50 b50
     """, ['a50 b50 @b50'], {'slop_ms': 5, 'queue_size': 3}),
    ('queue overflow: the oldest kept message is still matched', """
        a: 0 10 20 30 40 50
        b: 20 50
        arrival: a0 a10 a20 a30 a40 b20 a50 b50
     """, ['a20 b20 @b20', 'a50 b50 @b50'], {'slop_ms': 5, 'queue_size': 3}),
    ('b goes silent and comes back: sets resume, stale a frames are not used', """
        a: 0 33 66 100 133 166 200 233 266 300 333
        b: 1 34 267 301 334
     """, ['a0 b1 @a33', 'a33 b34 @a66', 'a266 b267 @a300', 'a300 b301 @a333'],
     {'slop_ms': 10, 'queue_size': 4}),
    ('one camera passes every message through at once', """
        a: 0 33 34 100 133
     """, ['a0 @a0', 'a33 @a33', 'a34 @a34', 'a100 @a100', 'a133 @a133'], {'slop_ms': 10}),
]


@pytest.mark.parametrize('name,table,expected,options', CASES, ids=[c[0] for c in CASES])
def test_timeline(name, table, expected, options):
    options = dict(options)
    slop_ms = options.pop('slop_ms', None)
    _, emitted, _ = run_timeline(table, slop_ms=slop_ms, **options)
    assert emitted == expected


def test_dropped_counts_unused_messages():
    # imperfect match: a2 and a3 are skipped over for ever; b7 waits for a partner.
    sync, _, _ = run_timeline("""
        a: 0 2 3 6
        b: 1 5 7
    """)
    assert sync.dropped == 2
    assert sync.dropped_per_key == {'a': 2, 'b': 0}
    assert sync.pending() == {'a': 0, 'b': 1}

    # Overflow drops a0, a10 (then a20); b10's partner is gone, so b10 is dropped beyond slop,
    # and a30, a40 are too old for b50.
    sync, _, _ = run_timeline("""
        a: 0 10 20 30 40 50
        b: 10 50
        arrival: a0 a10 a20 a30 a40 b10 a50 b50
    """, slop_ms=5, queue_size=3)
    assert sync.dropped_per_key == {'a': 5, 'b': 1}
    assert sync.pending() == {'a': 0, 'b': 0}


def test_time_jump_raises_without_changing_state_then_reset_recovers():
    sec = 1000 * MS
    sync = ApproximateTimeSynchronizer(['a', 'b'], 10 * MS)
    assert sync.add('a', 100 * sec, 'a100') == []
    assert sync.add('b', 100 * sec, 'b100') == [{'a': (100 * sec, 'a100'),
                                                 'b': (100 * sec, 'b100')}]
    assert sync.add('a', 100 * sec + 33 * MS, 'a100.033') == []
    with pytest.raises(TimeJumpError) as info:
        sync.add('b', 5 * MS, 'b0.005')  # bag looped
    err = info.value
    assert isinstance(err, ValueError) and isinstance(err, StampOrderError)
    assert (err.key, err.stamp_ns, err.last_ns) == ('b', 5 * MS, 100 * sec)
    assert "'b'" in str(err) and 'reset' in str(err)
    assert sync.pending() == {'a': 1, 'b': 0} and sync.dropped == 0  # untouched

    sync.reset()
    assert sync.dropped == 1  # a100.033 was never used
    assert sync.pending() == {'a': 0, 'b': 0} and sync.last_stamp('a') is None
    # After the reset the loop's stamps synchronise as from a fresh start.
    assert sync.add('b', 5 * MS, 'b0.005') == []
    assert sync.add('a', 0, 'a0') == []  # not yet provably best: a's next may be nearer
    assert sync.add('a', 33 * MS, 'a0.033') == [{'a': (0, 'a0'), 'b': (5 * MS, 'b0.005')}]
    assert sync.add('b', 33 * MS, 'b0.033') == [{'a': (33 * MS, 'a0.033'),
                                                'b': (33 * MS, 'b0.033')}]


def test_out_of_order_within_tolerance_is_dropped_and_sync_continues():
    sync = ApproximateTimeSynchronizer(['a', 'b'], 10 * MS)
    sync.add('a', 0, 'a0')
    sync.add('a', 33 * MS, 'a33')
    with pytest.raises(OutOfOrderError) as info:
        sync.add('a', 20 * MS, 'a20')
    assert info.value.key == 'a' and not isinstance(info.value, TimeJumpError)
    assert sync.out_of_order == {'a': 1, 'b': 0}
    assert sync.dropped == 1 and sync.last_stamp('a') == 33 * MS
    sets = sync.add('b', 1 * MS, 'b1') + sync.add('b', 34 * MS, 'b34')
    sets += sync.add('a', 66 * MS, 'a66')
    assert [(s['a'][1], s['b'][1]) for s in sets] == [('a0', 'b1'), ('a33', 'b34')]
    # Equal stamps on a key are not out of order.
    sync.add('b', 66 * MS, 'b66')
    assert sync.add('b', 66 * MS, 'b66bis') == []


def test_jump_tolerance_is_configurable():
    sync = ApproximateTimeSynchronizer(['a'], 0, jump_tolerance_ns=0)
    sync.add('a', 10, 'x')
    with pytest.raises(TimeJumpError):
        sync.add('a', 9, 'y')


def test_random_streams_keep_invariants():
    # 1-4 jittery cameras with missing frames; run_timeline checks the invariants.
    rng = random.Random(4)
    for trial in range(30):
        n_keys = rng.randint(1, 4)
        keys = 'abcd'[:n_keys]
        rows = []
        for k in keys:
            t, stamps = rng.uniform(0, 30), []
            while t < 600:
                if rng.random() > 0.15:
                    stamps.append(round(t, 3))
                t += rng.uniform(20, 45)
            rows.append(f'{k}: ' + ' '.join(f'{s:g}' for s in stamps))
        sync, emitted, arrival = run_timeline(
            '\n'.join(rows), slop_ms=rng.choice([0, 5, 15, 40]),
            queue_size=rng.randint(1, 6), min_period_ns=rng.choice([None, 15 * MS]))
        if n_keys == 1:
            assert len(emitted) == len(arrival)


def test_bad_arguments():
    with pytest.raises(ValueError, match='at least one key'):
        ApproximateTimeSynchronizer([], 0)
    with pytest.raises(ValueError, match='unique'):
        ApproximateTimeSynchronizer(['a', 'a'], 0)
    with pytest.raises(ValueError, match='slop_ns'):
        ApproximateTimeSynchronizer(['a'], -1)
    with pytest.raises(TypeError, match='nanoseconds'):
        ApproximateTimeSynchronizer(['a'], 0.03)
    with pytest.raises(ValueError, match='queue_size'):
        ApproximateTimeSynchronizer(['a'], 0, 0)
    with pytest.raises(ValueError, match='unknown keys'):
        ApproximateTimeSynchronizer(['a'], 0, min_period_ns={'z': 1})
    sync = ApproximateTimeSynchronizer(['left', 'right'], 0)
    with pytest.raises(ValueError, match=r"unknown key 'middle'.*'left', 'right'"):
        sync.add('middle', 0, None)


def test_detect_time_jump():
    assert not detect_time_jump(None, 0, 10)
    assert not detect_time_jump(100, 200, 10)
    assert not detect_time_jump(100, 90, 10)  # within tolerance
    assert detect_time_jump(100, 89, 10)
    assert detect_time_jump(5_000_000_000, 0)  # default tolerance 1 s


def test_nearest_cache_lookup_within_slop():
    cache = NearestCache(maxlen=5)
    assert cache.nearest(0, 10) is None and cache.latest() is None
    for t in (0, 33, 66, 100):
        cache.add(t * MS, f'info{t}')
    assert cache.nearest(30 * MS, 5 * MS) == 'info33'
    assert cache.nearest(50 * MS, 10 * MS) is None  # 16 and 17 ms away
    assert cache.nearest(50 * MS, 17 * MS) == 'info66'
    assert cache.nearest(83 * MS, 17 * MS) == 'info100'  # tie: later stamp wins
    assert cache.nearest(200 * MS, 100 * MS) == 'info100'
    assert cache.latest() == (100 * MS, 'info100')
    with pytest.raises(ValueError):
        cache.nearest(0, -1)


def test_nearest_cache_evicts_by_arrival_so_a_loop_keeps_new_messages():
    cache = NearestCache(maxlen=3)
    for t in (1000, 1033, 1066):
        cache.add(t * MS, f'old{t}')
    for t in (0, 33):  # bag looped: older stamps, newer messages
        cache.add(t * MS, f'new{t}')
    assert len(cache) == 3
    assert cache.nearest(0, 5 * MS) == 'new0'
    assert cache.nearest(33 * MS, 5 * MS) == 'new33'
    assert cache.nearest(1000 * MS, 5 * MS) is None  # evicted first
    assert cache.nearest(1066 * MS, 5 * MS) == 'old1066'
    assert cache.latest() == (33 * MS, 'new33')
    cache.clear()
    assert len(cache) == 0 and cache.latest() is None


def test_nearest_cache_drop_after_keeps_the_new_timeline_in_arrival_order():
    cache = NearestCache(maxlen=4)
    for t in (0, 1000, 1033):
        cache.add(t * MS, f'old{t}')
    cache.add(5 * MS, 'new5')             # looped: arrived last, stamped early
    cache.drop_after(500 * MS)
    assert len(cache) == 2 and cache.latest() == (5 * MS, 'new5')
    assert cache.nearest(1000 * MS, 50 * MS) is None
    assert cache.nearest(0, 1 * MS) == 'old0'
    cache.drop_after(-1)
    assert len(cache) == 0 and cache.latest() is None


def _fmt(s, keys):
    return ' '.join(s[k][1] for k in keys)


def test_flush_emits_the_last_sets_a_live_stream_would_wait_for():
    # The last pair (a30, b31) is only proven best by a later message, which a bag never has.
    sync, emitted, _ = run_timeline('''
        a: 0 10 20 30
        b: 1 11 21 31
    ''', slop_ms=5)
    assert [e.split(' @')[0] for e in emitted] == ['a0 b1', 'a10 b11', 'a20 b21']
    tail = sync.flush()
    assert [_fmt(s, ['a', 'b']) for s in tail] == ['a30 b31']
    assert sync.pending() == {'a': 0, 'b': 0}
    assert sync.flush() == []


def test_flush_gives_what_more_messages_would_have_given():
    # Whatever the live policy emits once later messages arrive, flush emits at the end.
    rng = random.Random(5)
    far = 100_000
    for _ in range(40):
        stamps = {k: sorted(rng.sample(range(0, 200, 3), rng.randint(1, 8))) for k in 'abc'}
        table = '\n'.join(f'{k}: ' + ' '.join(map(str, v)) for k, v in stamps.items())
        sync, emitted, arrival = run_timeline(table, slop_ms=20)
        flushed = [_fmt(s, list('abc')) for s in sync.flush()]
        # reference: the same stream followed by a far-future message on every key
        ref = ApproximateTimeSynchronizer(list('abc'), 20 * MS, 10)
        got = []
        for key, st in arrival + [(k, far) for k in 'abc']:
            got += [_fmt(s, list('abc')) for s in ref.add(key, round(st * MS), _token(key, st))]
        got = [g for g in got if f'a{far}' not in g]
        assert [e.split(' @')[0] for e in emitted] + flushed == got, table


def test_flush_counts_unmatched_messages_as_dropped():
    sync, _, _ = run_timeline('''
        a: 0 10 20
        b: 1
    ''', slop_ms=5)
    before = sync.dropped
    sync.flush()
    assert sync.dropped == before + 2 and sync.pending() == {'a': 0, 'b': 0}
