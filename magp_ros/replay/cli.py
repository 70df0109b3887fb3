"""magp_replay's command line."""

import argparse
import pathlib
import sys


from magp_ros.replay import fleet
from magp_ros.replay.play import play
from magp_ros.replay.run import replay


# =============================================================================================
# Command line
# =============================================================================================

def build_parser():
    ap = argparse.ArgumentParser(
        prog='magp_replay',
        description='Run a recorded bag through the magp_node pipeline into a new bag, or '
                    'play it into a live ROS graph (--play).',
        epilog='Exit status: 0 done, 1 damaged input, nothing processed or a worker died, 2 bad '
               'arguments / refused / a model that does not load, 130 interrupted.')
    ap.add_argument('input', help='rosbag2 directory, .mcap, .db3 or ROS 1 .bag, or a folder '
                    'of them (a fleet run, doc/fleet.md)')
    ap.add_argument('more_inputs', nargs='*', metavar='MORE',
                    help='more bags (or folders of them): a fleet run')
    ap.add_argument('-o', '--output', help='output rosbag2 directory (mcap); for several bags '
                    'a folder: a bag and eval JSON per input, and fleet_summary.json/.md')
    ap.add_argument('--params-file', help='magp_node params file (default: INPUT.yaml next to '
                    'the bag if there is one, else the node defaults)')
    ap.add_argument('-p', '--param', action='append', metavar='NAME=VALUE',
                    help='override one parameter, e.g. -p device=cuda -p resolution=256')
    ap.add_argument('--cameras', nargs='+', metavar='NS', help='camera namespaces, in order')
    ap.add_argument('--start', type=float, default=0.0, metavar='SEC',
                    help='skip SEC seconds from the start of the bag')
    ap.add_argument('--duration', type=float, metavar='SEC', help='process SEC seconds')
    ap.add_argument('--max-sets', type=int, metavar='N', help='stop after N processed sets')
    ap.add_argument('--include-inputs', action='store_true',
                    help='copy every input topic into the output too')
    ap.add_argument('--eval', action='store_true',
                    help='score against <camera>/gt/depth and gt/poses; JSON next to OUTPUT')
    ap.add_argument('--preview', metavar='PNG', help='write a preview image of one set')
    ap.add_argument('--overwrite', action='store_true', help='replace an existing OUTPUT')
    ap.add_argument('--compression', choices=('zstd', 'none'), default='zstd',
                    help='mcap chunk compression of OUTPUT (default zstd, level 1: about 1.5x '
                         'smaller; none: faster to write)')
    ap.add_argument('-j', '--jobs', type=int, default=0, metavar='N',
                    help='worker processes running the model side by side (default 0: 2 on a '
                         'CPU with 2+ cores for bags of 150+ sets, else 1); num_threads is then '
                         'per worker (0: the cores but one, shared out)')
    ap.add_argument('-q', '--quiet', action='store_true', help='no progress bar')
    g = ap.add_argument_group('play')
    g.add_argument('--play', action='store_true', help='publish the bag instead')
    g.add_argument('--rate', type=float, default=1.0, help='playback speed factor')
    g.add_argument('--loop', action='store_true', help='start over at the end')
    g.add_argument('--clock', action='store_true', help='publish /clock (for use_sim_time)')
    g.add_argument('--delay', type=float, default=0.0, metavar='SEC',
                   help='wait SEC seconds after creating the publishers before playing')
    g.add_argument('--topics', nargs='+', metavar='TOPIC',
                   help='topics to play (default: all but ground truth)')
    fleet.add_arguments(ap)
    return ap


def main(argv=None):
    ap = build_parser()
    args = ap.parse_args(argv)
    many = fleet.is_fleet(args)
    if args.play:
        if many:
            ap.error('--play takes one bag')
        if not args.rate > 0 or args.delay < 0:
            ap.error('--rate must be > 0 and --delay >= 0')
        return play(args)
    if not args.output:
        ap.error('-o/--output is required (or --play)')
    if args.max_sets is not None and args.max_sets < 1:
        ap.error('--max-sets must be >= 1')
    if args.jobs < 0:
        ap.error('--jobs must be >= 0 (0: automatic)')
    if args.start < 0 or (args.duration is not None and args.duration <= 0):
        ap.error('--start must be >= 0 and --duration > 0')
    if many:
        return fleet.main(ap, args)
    inp = pathlib.Path(args.input).resolve()
    outp = pathlib.Path(args.output).resolve()
    if outp == inp or inp in outp.parents or outp in inp.parents:
        ap.error(f'output {args.output} would overlap the input {args.input}')
    status, _ = replay(args)
    return status


if __name__ == '__main__':
    sys.exit(main())
