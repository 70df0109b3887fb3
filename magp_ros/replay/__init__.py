"""magp_replay: run a recorded bag through magp_node's pipeline offline, or play it live.

    magp_replay INPUT -o OUTPUT [--params-file config/magp.yaml] [--cameras A B ...]
                [--start SEC] [--duration SEC] [--max-sets N] [--include-inputs] [--eval]
                [--preview PNG] [--overwrite] [--jobs N] [-p NAME=VALUE ...]
    magp_replay --play INPUT [--rate R] [--loop] [--clock] [--topics T ...]
    magp_replay INPUT INPUT ... -o OUTDIR [--ray [ADDRESS]] [...]   (or a folder of bags)

Several inputs, a folder of bags or --ray make a fleet run (`magp_ros.replay.fleet`,
doc/fleet.md): each bag replayed as a single run would, into OUTDIR/<name>.

INPUT is a rosbag2 directory (sqlite3 or mcap), a single .db3 / .mcap file, or a ROS 1 .bag
(read with rosbags; opened read-only). Messages go through the very code the live node runs
(`magp_ros.pipeline`: InputAssembler -> Pipeline -> output messages), keyed by their header
stamps as the node's callbacks are; the outputs go into a new rosbag2 mcap bag, receive time
= the input set's stamp, under the node's topic names (`/magp/points`,
`/<camera>/magp/depth`, ...).

Without --params-file, a file `<INPUT>.yaml` next to the bag is used when there is one (the
sample bags in bags/ ship theirs). Without --cameras, the params file's `cameras` are used
when it sets them, else cameras are discovered: every namespace with an Image `image_topic`
and a CameraInfo `camera_info_topic`.

Safety: OUTPUT is written as `OUTPUT.incomplete/` and renamed when done, so an interrupted
run never leaves a bag that looks complete; an existing OUTPUT is replaced only with
--overwrite. A damaged input (truncated mcap, corrupt chunk, undecodable messages) is
processed as far as it can be read, the damage reported, and the exit status is 1.

Speed: with --jobs N (by default 2 on a CPU with 2+ cores for a bag of 150 sets or more) the
sets run through N worker processes side by side (`magp_ros.replay.workers`); the outputs are the
same bytes, in the same order.

Exit status: 0 done; 1 damaged input, nothing processed, or a worker process died; 2 bad
arguments, refused (OUTPUT exists), or the model does not load; 130 interrupted.
"""

from magp_ros.replay.bag_input import BagInput, InputError, discover_cameras
from magp_ros.replay.bag_output import BagOutput, OutputExists
from magp_ros.replay.cli import build_parser, main
from magp_ros.replay.console import EXIT_DAMAGED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from magp_ros.replay.evaluate import Evaluator, metrics_markdown
from magp_ros.replay.play import play
from magp_ros.replay.preview import Preview
from magp_ros.replay.run import replay

__all__ = ['EXIT_DAMAGED', 'EXIT_INTERRUPTED', 'EXIT_OK', 'EXIT_USAGE', 'BagInput', 'BagOutput', 'Evaluator', 'InputError', 'OutputExists', 'Preview',
           'build_parser', 'discover_cameras', 'main', 'metrics_markdown', 'play', 'replay']
