"""Playing a bag live on the ROS graph (magp_replay --play)."""

import importlib
import time


from magp_ros.replay.bag_input import NS, BagInput, InputError, _rel
from magp_ros.replay.console import EXIT_DAMAGED, EXIT_OK, EXIT_USAGE, say as _say, warn as _warn


# =============================================================================================
# Play
# =============================================================================================

def _is_ground_truth(topic):
    parts = _rel(topic).split('/')
    return 'gt' in parts


def play(args):
    """Publish the bag's topics with their original timing (scaled by --rate)."""
    import rclpy
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                           qos_profile_sensor_data)
    try:
        bag = BagInput(args.input)
    except InputError as exc:
        _warn(f'magp_replay: {exc}')
        return EXIT_DAMAGED
    with bag:
        if args.topics:
            wanted = {t for t in bag.topics if _rel(t) in {_rel(x) for x in args.topics}}
            missing = sorted({_rel(x) for x in args.topics} - {_rel(t) for t in wanted})
            if missing:
                _warn(f'magp_replay: not in the bag: {missing}')
                return EXIT_USAGE
        else:
            wanted = {t for t in bag.topics if not _is_ground_truth(t)}
        classes = {}
        for t in sorted(wanted):
            pkg, _, name = bag.topics[t].split('/')
            try:
                classes[t] = getattr(importlib.import_module(f'{pkg}.msg'), name)
            except (ImportError, AttributeError):
                _warn(f'magp_replay: no rclpy message type {bag.topics[t]} for {t}; not played')
        if not classes:
            _warn('magp_replay: nothing to play')
            return EXIT_USAGE
        rclpy.init(args=None)
        node = rclpy.create_node('magp_replay_player')
        latched = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        pubs = {t: node.create_publisher(c, '/' + _rel(t), latched if _rel(t) == 'tf_static'
                                         else qos_profile_sensor_data)
                for t, c in classes.items()}
        clock_pub = None
        if args.clock:
            from rosgraph_msgs.msg import Clock
            clock_pub = node.create_publisher(Clock, '/clock', 10)
        _say(f'playing {bag.path} at rate {args.rate:g}: ' + ', '.join(
            '/' + _rel(t) for t in sorted(pubs)) + (' (+ /clock)' if clock_pub else ''))
        rate = float(args.rate)
        published = 0
        if args.delay:
            time.sleep(args.delay)  # let subscribers discover the publishers first
        status = EXIT_OK
        try:
            while True:
                wall0 = time.monotonic()
                bag0 = bag.start_ns
                last_clock = 0.0
                for topic, msgtype, log_ns, raw in bag.messages(set(pubs)):
                    target = wall0 + (log_ns - bag0) / NS / rate
                    while True:
                        now = time.monotonic()
                        if clock_pub is not None and now - last_clock >= 0.01:
                            bag_now = bag0 + int(min(now - wall0, target - wall0) * rate * NS)
                            _publish_clock(clock_pub, bag_now)
                            last_clock = now
                        if now >= target:
                            break
                        time.sleep(min(target - now, 0.01))
                    if clock_pub is not None:
                        _publish_clock(clock_pub, log_ns)
                    try:
                        pubs[topic].publish(bytes(bag.to_cdr(raw, msgtype)))
                    except Exception as exc:  # noqa: BLE001 - one bad message never stops play
                        _warn(f'magp_replay: {topic}: not published: {exc}')
                        continue
                    published += 1
                if bag.damage:
                    status = EXIT_DAMAGED
                if not args.loop:
                    break
                _say(f'looping ({published} messages so far)')
        except KeyboardInterrupt:
            pass
        finally:
            _say(f'published {published} messages')
            node.destroy_node()
            rclpy.try_shutdown()
        for d in bag.damage:
            _warn(f'magp_replay: damaged input: {d}')
        return status


def _publish_clock(pub, ns):
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    pub.publish(Clock(clock=Time(sec=int(ns // NS), nanosec=int(ns % NS))))
