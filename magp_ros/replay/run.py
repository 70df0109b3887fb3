"""One bag through the node's pipeline: sets in, output bag (and eval, preview) out."""

import json
import pathlib
import signal
import sys
import time
from collections import Counter, defaultdict


from magp_ros.replay.bag_input import IMAGE, NS, BagInput, InputError, _input_topics, _jazzy, _rel, choose_transports, discover_cameras, input_msgtype
from magp_ros.replay.bag_output import BagOutput, OutputExists, _atomic_write
from magp_ros.replay.console import EXIT_DAMAGED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, say as _say, warn as _warn
from magp_ros.replay.evaluate import Evaluator, metrics_markdown
from magp_ros.replay.preview import Preview


# =============================================================================================
# Replay
# =============================================================================================

class _Interrupted(BaseException):
    """SIGTERM, raised in the main thread wherever it is: a BaseException like
    KeyboardInterrupt, so that no `except Exception` on the way (a set that fails is skipped
    and counted) takes it for a bad set and carries on."""


def _on_sigterm(signum, frame):
    raise _Interrupted()


def _load_params(args, bag_path):
    from magp_ros import params as P
    source = None
    path = args.params_file
    if path is None:
        sibling = pathlib.Path(str(bag_path).rstrip('/') + '.yaml')
        if sibling.is_file():
            path, source = sibling, f'{sibling} (found next to the bag)'
    if path is None:
        params = P.Params()
        source = 'defaults (no --params-file)'
    else:
        params = P.load_params_file(path)
        source = source or str(path)
    values = params.to_dict()
    for item in args.param or ():
        if '=' not in item:
            raise ValueError(f'--param {item!r}: expected NAME=VALUE')
        import yaml
        name, text = item.split('=', 1)
        values[name.strip()] = yaml.safe_load(text)
    return P.Params.from_dict(values, ignored=params.ignored), source


def _with_cameras(params, cameras):
    from magp_ros.params import PER_CAMERA_PREFIXES, Params
    values = params.to_dict()
    values['cameras'] = list(cameras)
    for name in [k for k in values if k.startswith(PER_CAMERA_PREFIXES)]:
        if name.split('.', 1)[1] not in cameras:
            del values[name]
    return Params.from_dict(values, ignored=params.ignored)


def replay(args):
    """Run the replay for parsed `args`; returns (exit status, stats dict)."""
    from magp_ros.params import Params
    from magp_ros.assembler import InputAssembler, SkippedSet
    from magp_ros.pipeline import Pipeline, make_reconstructor
    from magp_ros.replay import workers
    import msg_adapters

    t_start = time.perf_counter()
    stats = {'sets_found': 0, 'sets_processed': 0, 'sets_skipped': 0}
    # called with the number of sets processed so far after each one (the fleet's progress)
    on_set = getattr(args, 'on_set', None)
    try:
        bag = BagInput(args.input)
    except InputError as exc:
        _warn(f'magp_replay: {exc}')
        return EXIT_DAMAGED, stats
    with bag:
        _say(f'input: {bag.path} ({bag.format}, {(bag.end_ns - bag.start_ns) / NS:.1f} s, '
             f'{sum(bag.counts.values())} messages, {len(bag.topics)} topics)')
        try:
            params, source = _load_params(args, bag.path)
        except (ValueError, OSError) as exc:
            _warn(f'magp_replay: {exc}')
            return EXIT_USAGE, stats
        _say(f'params: {source}')
        if params.ignored:
            _say(f'  not magp_node parameters, ignored: {", ".join(params.ignored)}')

        found = discover_cameras(bag.topics, params)
        _say(f'cameras discovered in the bag: {", ".join(found) if found else "none"} '
             f'(namespaces with {params.image_topic} or {params.image_topic}/compressed, and '
             f'{params.camera_info_topic})')
        if args.cameras:
            cameras, why = list(args.cameras), '--cameras'
        elif tuple(params.cameras) != Params().cameras:
            cameras, why = list(params.cameras), 'params file'
        else:
            cameras, why = found, 'discovered'
        # A damaged or empty bag that yields no (usable) camera is nothing processed, not a
        # usage error.
        unusable = EXIT_DAMAGED if bag.damage or not sum(bag.counts.values()) else EXIT_USAGE
        if not cameras:
            _warn('magp_replay: no cameras: none found in the bag and none given (--cameras '
                  'or cameras: in the params file)')
            for d in bag.damage:
                _warn(f'  damaged: {d}')
            return unusable, stats
        try:
            params = _with_cameras(params, cameras)
            params, notes = choose_transports(params, bag.topics)
        except ValueError as exc:
            _warn(f'magp_replay: {exc}')
            return EXIT_USAGE, stats
        for note in notes:
            _say(f'transport: {note}')
        types = {_rel(t): mt for t, mt in bag.topics.items()}
        absent = [c for c in cameras if types.get(_rel(params.topic(c, 'image'))) !=
                  input_msgtype(params, c, 'image')]
        if absent:
            _warn(f'magp_replay: camera(s) {absent} have no {params.image_topic} topic of type '
                  f'{IMAGE} (nor {params.image_topic}/compressed of type '
                  'sensor_msgs/msg/CompressedImage) in the bag; cameras found: '
                  f'{found}')
            for d in bag.damage:
                _warn(f'  damaged: {d}')
            return unusable, stats
        inputs = _input_topics(params, bag.topics, warn=_warn)
        _say(f'cameras used ({why}): {", ".join(cameras)}')
        for cam in cameras:
            got = [k for t, (c, k) in inputs.items() if c == cam]
            pose = 'pose topic' if 'pose' in got else (
                'extrinsics' if params.cam_to_world(cam) is not None else 'predicted')
            _say(f'  {cam}: {", ".join(got)}; pose: {pose}')

        evaluator = None
        if args.eval:
            evaluator = Evaluator(bag, params)
            if not evaluator.usable:
                _warn(f'magp_replay: --eval: the bag has no ground truth for this '
                      f'({", ".join(evaluator.missing)}); metrics skipped')
                evaluator = None
            else:
                scored = [k for k, v in evaluator.scored.items() if v]
                _say(f'eval: scoring {", ".join(scored)}' + ''.join(
                    f'; skipping {k} ({why})' for k, why in evaluator.skipped.items()))

        start_ns = bag.start_ns + int(round((args.start or 0.0) * NS))
        stop_ns = None if args.duration is None else start_ns + int(round(args.duration * NS))
        window = ((stop_ns or bag.end_ns) - start_ns) / max(1, bag.end_ns - bag.start_ns)
        first_images = bag.counts.get(next((t for t, (c, k) in inputs.items()
                                            if c == cameras[0] and k == 'image'), ''), 0)
        expected = int(round(first_images * min(1.0, max(0.0, window))))
        if args.max_sets:
            expected = min(expected, args.max_sets)

        try:
            out = BagOutput(args.output, overwrite=args.overwrite, compression=args.compression)
        except OutputExists as exc:
            _warn(f'magp_replay: {exc}')
            return EXIT_USAGE, stats
        except (OSError, ValueError) as exc:
            _warn(f'magp_replay: cannot write {args.output}: {exc}')
            return EXIT_USAGE, stats

        preview = Preview(expected // 2, params.world_frame) if args.preview else None
        problems = Counter()
        shown = set()

        def report(problem):
            key = (problem.topic, problem.category)
            problems[key] += 1
            if key not in shown:
                shown.add(key)
                _warn(f'  problem: {problem} (further ones counted)')

        skipped = Counter()
        decode_failures = Counter()
        timings = defaultdict(float)
        n_out = 0
        last_stamp = None
        period_ns = int(NS / params.max_rate) if params.max_rate > 0 else 0
        old_term = signal.signal(signal.SIGTERM, _on_sigterm)
        # Also when started with SIGINT ignored (a background job): an interrupt must still
        # remove the incomplete output.
        old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
        bar = None
        status = EXIT_OK
        jobs = args.jobs or workers.auto_jobs(params.device, expected)
        pool = None
        inflight = workers.InOrder(2 * jobs)
        last_submitted = None
        try:
            assembler = InputAssembler(params, report=report)
            try:
                if jobs > 1:
                    pool = workers.PipelinePool(params, jobs, _jazzy)
                    size = pool.wait_ready()
                    how = f'{jobs} worker processes, {pool.threads} model thread(s) each'
                else:
                    pipeline = Pipeline(make_reconstructor(params), params, out.ts)
                    size = pipeline.rec.input_size
                    how = '1 process'
            except (ValueError, OSError, RuntimeError, AssertionError) as exc:
                # weights missing or not ours, a device torch does not have (for CUDA when it
                # was built without, torch raises AssertionError): the user's to fix
                if isinstance(exc, workers.BrokenProcessPool):
                    raise
                out.abort()
                _warn(f'magp_replay: cannot load the model: {exc}')
                return EXIT_USAGE, stats
            stats['jobs'] = jobs
            _say(f'model: input {size[0]}x{size[1]}, device {params.device}, {how}; writing '
                 f'{out.path}')
            if sys.stderr.isatty() and not args.quiet:
                from tqdm import tqdm
                bar = tqdm(total=expected or None, unit='set', file=sys.stderr,
                           dynamic_ncols=True, leave=False)

            def finish(item, result, exc):
                nonlocal last_stamp, n_out
                s, log_ns = item
                if exc is not None:
                    if not isinstance(exc, SkippedSet):
                        raise exc
                    for p in exc.problems:
                        report(p)
                    skipped[', '.join(sorted({p.category for p in exc.problems})) or
                            'skipped'] += 1
                    return
                for p in result.problems:
                    report(p)
                t0 = time.perf_counter()
                if pool is not None:
                    for topic, msgtype, cdr in pool.wire(result):
                        out.write_raw('/' + topic.lstrip('/'), msgtype, cdr, s.stamp_ns)
                        n_out += 1
                    if evaluator is not None or preview is not None:
                        result = pool.messages(result)
                else:
                    for topic, msg in result:
                        out.write('/' + topic.lstrip('/'), msg, s.stamp_ns)
                        n_out += 1
                timings['write'] += time.perf_counter() - t0
                for k, v in result.timings.items():
                    timings[k] += v
                last_stamp = s.stamp_ns
                stats['sets_processed'] += 1
                if evaluator is not None:
                    evaluator.add_result(s, result, log_ns)
                if preview is not None:
                    preview.offer(stats['sets_processed'] - 1, s, result)
                if bar is not None:
                    bar.update(1)
                if on_set is not None:
                    on_set(stats['sets_processed'])

            def drain():
                while inflight:
                    finish(*inflight.pop())

            def process(s, log_ns):
                """Run set `s` (with workers: start it; results are taken in order). False
                once --max-sets sets are done."""
                nonlocal last_submitted
                if pool is not None and args.max_sets:
                    # start no more sets than --max-sets could still use
                    while inflight and stats['sets_processed'] + len(inflight) >= args.max_sets:
                        finish(*inflight.pop())
                if args.max_sets and stats['sets_processed'] >= args.max_sets:
                    return False
                stats['sets_found'] += 1
                if period_ns and last_submitted is not None and \
                        s.stamp_ns - last_submitted < period_ns:
                    drain()       # max_rate counts from the last set processed, not skipped
                    if last_stamp is not None and s.stamp_ns - last_stamp < period_ns:
                        skipped['max_rate'] += 1
                        return True
                last_submitted = s.stamp_ns
                if pool is None:
                    try:
                        result, exc = pipeline.process(s), None
                    except SkippedSet as skip:
                        result, exc = None, skip
                    finish((s, log_ns), result, exc)
                    return True
                inflight.push((s, log_ns), pool.submit(s))
                while inflight.full():
                    finish(*inflight.pop())
                return True

            wanted = set(inputs)
            if evaluator is not None:
                wanted |= set(evaluator.topics)
            copy_all = args.include_inputs
            done = False
            t_read = time.perf_counter()
            for topic, msgtype, log_ns, raw in bag.messages(
                    None if copy_all else wanted, start_ns, stop_ns):
                if copy_all:
                    try:
                        out.write_raw(topic, msgtype, bag.to_cdr(raw, msgtype), log_ns,
                                      msgdef=None if msgtype in out.ts.types else
                                      bag.msgdef(msgtype))
                    except Exception as exc:  # noqa: BLE001 - undecodable: count, go on
                        decode_failures[topic] += 1
                        continue
                    if topic not in wanted:
                        continue
                try:
                    msg = bag.deserialize(raw, msgtype)
                    stamp = msg_adapters.stamp_to_ns(msg.header.stamp)
                except Exception:  # noqa: BLE001 - malformed message bytes
                    decode_failures[topic] += 1
                    continue
                if topic in inputs:
                    cam, kind = inputs[topic]
                    if pool is not None and bag.cdr_is_jazzy(msgtype):
                        pool.remember(msg, raw)
                    for s in assembler.add(cam, kind, stamp, msg):
                        if not process(s, log_ns):
                            done = True
                            break
                elif evaluator is not None:
                    evaluator.add_gt(topic, msg, log_ns)
                if done:
                    break
            if not done:
                for s in assembler.flush():
                    if not process(s, bag.end_ns):
                        break
            drain()
            if pool is not None:
                pool.close()          # every result is in: let the workers exit
                pool = None
            done = done or bool(args.max_sets and stats['sets_processed'] >= args.max_sets)
            if evaluator is not None and done:
                # Ground truth of the last sets may still follow in the bag.
                for topic, msgtype, log_ns, raw in bag.messages(
                        evaluator.topics, log_ns, log_ns + evaluator.GT_WAIT_NS):
                    try:
                        evaluator.add_gt(topic, bag.deserialize(raw, msgtype), log_ns)
                    except Exception:  # noqa: BLE001
                        decode_failures[topic] += 1
            wall_read = time.perf_counter() - t_read
            if bar is not None:
                bar.close()
                bar = None
            out.commit()
        except (KeyboardInterrupt, _Interrupted):
            if bar is not None:
                bar.close()
            out.abort()
            _warn(f'magp_replay: interrupted; removed the incomplete output {out.tmp}')
            return EXIT_INTERRUPTED, stats
        except workers.BrokenProcessPool:
            if bar is not None:
                bar.close()
            out.abort()
            cause = pool.death_cause() if pool is not None else ''
            how = (f'{cause}; ' if cause else '') + ('out of memory? ' if 'SIGKILL' in cause else '')
            _warn(f'magp_replay: a worker process died ({how}its error, if it had one, is above; '
                  f'--jobs 1 runs without workers); removed the incomplete output {out.tmp}')
            return EXIT_DAMAGED, stats
        except BaseException:
            if bar is not None:
                bar.close()
            out.abort()
            raise
        finally:
            if pool is not None:
                pool.close(cancel=True)
            signal.signal(signal.SIGTERM, old_term)
            signal.signal(signal.SIGINT, old_int)

        wall = time.perf_counter() - t_start
        stats.update(
            sets_skipped=sum(skipped.values()), skipped=dict(skipped),
            unmatched_images=int(getattr(assembler.sync, 'dropped', 0) or 0),
            decode_failures=dict(decode_failures), damage=list(bag.damage),
            problems={f'{t or "model"}: {c}': n for (t, c), n in problems.items()},
            wall_s=wall, loop_s=wall_read,
            sets_per_s=stats['sets_processed'] / wall_read if wall_read > 0 else 0.0,
            timings_s=dict(timings), output=str(out.path), output_messages=n_out,
            output_bytes=out.size())

        _say('')
        _say('summary')
        _say(f'  sets found       {stats["sets_found"]}')
        _say(f'  processed        {stats["sets_processed"]}')
        why = ', '.join(f'{n} {k}' for k, n in skipped.items())
        _say(f'  skipped          {stats["sets_skipped"]}' + (f' ({why})' if why else ''))
        if stats['unmatched_images']:
            _say(f'  images in no set {stats["unmatched_images"]} (no partner within slop '
                 f'{params.slop:g} s)')
        if decode_failures:
            _say(f'  undecodable      {sum(decode_failures.values())} messages ('
                 + ', '.join(f'{t}: {n}' for t, n in decode_failures.items()) + '), skipped')
        if problems:
            _say('  input problems   ' + '; '.join(f'{t or "model"} {c}: {n}'
                                                   for (t, c), n in problems.items()))
        busy = sum(timings.values())
        split = ', '.join(f'{k} {100 * v / busy:.0f}%' for k, v in timings.items()) if busy \
            else ''
        _say(f'  throughput       {stats["sets_per_s"]:.2f} sets/s' +
             (f' ({split})' if split else ''))
        _say(f'  wall time        {wall:.1f} s')
        _say(f'  output           {out.path} ({n_out} messages, '
             f'{stats["output_bytes"] / 1e6:.1f} MB)')

        if bag.damage:
            _warn('magp_replay: the input is damaged; everything readable was processed:')
            for d in bag.damage:
                _warn(f'  {d}')
            status = EXIT_DAMAGED
        if decode_failures:
            status = EXIT_DAMAGED
        if stats['sets_processed'] == 0:
            _warn('magp_replay: no set was processed')
            status = EXIT_DAMAGED

        if evaluator is not None:
            evaluator.finish()
            summary = evaluator.summary()
            summary.update(bag=str(bag.path), output=str(out.path), cameras=cameras,
                           weights=params.weights or 'shipped', device=params.device,
                           params=params.to_dict())
            stats['eval'] = summary
            _say('')
            _say(f'metrics ({summary["sets_evaluated"]} sets against the bag\'s ground truth; '
                 'per set over all views, mean over sets)')
            _say(metrics_markdown(summary))
            json_path = out.path.parent / (out.path.name + '.eval.json')
            _atomic_write(json_path, json.dumps(summary, indent=2, default=str) + '\n')
            _say(f'metrics written to {json_path}')
        if preview is not None:
            caption = ''
            if evaluator is not None and stats['eval']['depth']:
                m = stats['eval']['depth']
                caption = f'depth AbsRel {m["absrel"]:.3f}, delta<1.25 {m["d1.25"]:.3f}'
            if preview.write(args.preview, caption, bag.start_ns):
                _say(f'preview written to {args.preview}')
    return status, stats
