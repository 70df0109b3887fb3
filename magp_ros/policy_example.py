"""magp_policy_example: a minimal policy node on MAGP geometry tokens. Copy it.

Subscribes to ``magp/tokens``; for the object under the pixel ``target_uv`` of the first
camera (normalised u, v in [0, 1], e.g. a user's click or a VLM's 2D grounding) it runs the
probe head (MetricGrounding with learned query tokens, trained by ``python -m magp_ros.training.probe``)
and publishes the object's centre in metres as geometry_msgs/PointStamped on
``target_position``, with the tokens' stamp and frame (magp_node's world_frame).

    ros2 run magp_ros magp_node --ros-args --params-file my_rig.yaml
    ros2 run magp_ros magp_policy_example --ros-args -p target_uv:="[0.4, 0.6]"

The head was trained on tokens computed with camera info, extrinsics and depth given.
"""
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from geometry_msgs.msg import PointStamped
import torch

import msg_adapters
from magp_ros.policy import TokenSubscriber
from magp_ros.probe_head import load_head, token_grid


class PolicyExample(Node):

    def __init__(self):
        super().__init__('magp_policy_example')
        self.declare_parameter('target_uv', [0.5, 0.5])   # pixel in camera 0, normalised
        self.declare_parameter('weights', '')              # '' = the shipped probe head
        self.declare_parameter('num_threads', 1)
        torch.set_num_threads(self.get_parameter('num_threads').value)
        self.head, meta = load_head(self.get_parameter('weights').value or None)
        self.grid = tuple(meta['grid'])
        self.publisher = self.create_publisher(PointStamped, 'target_position', 10)
        self.tokens = TokenSubscriber(self, callback=self.on_tokens)

    def on_tokens(self, stamp_ns, tokens, poses):
        views, per_view, channels = tokens.shape
        if channels != self.head.config['token_dim']:
            self.get_logger().warning(
                f'tokens have {channels} channels, the head expects {self.head.config["token_dim"]}',
                throttle_duration_sec=5.0)
            return
        grid = self.grid if per_view == 1 + self.grid[0] * self.grid[1] else token_grid(per_view)
        uv = [float(x) for x in self.get_parameter('target_uv').value]
        # The head also takes a second object (for distances); ask about the same one.
        clicks = torch.tensor([[uv, uv]], dtype=torch.float32)
        with torch.no_grad():
            centre = self.head(tokens[None], clicks, grid)['centre'][0].tolist()

        msg = PointStamped()
        msg.header.stamp = msg_adapters.ns_to_stamp(stamp_ns)
        msg.header.frame_id = self.tokens.frame_id
        msg.point.x, msg.point.y, msg.point.z = centre
        self.publisher.publish(msg)


def main(args=None):
    import argparse
    from rclpy.utilities import remove_ros_args
    argv = list(sys.argv if args is None else ['magp_policy_example', *args])
    argparse.ArgumentParser(
        prog='magp_policy_example', formatter_class=argparse.RawDescriptionHelpFormatter,
        description=__doc__).parse_args(remove_ros_args(argv)[1:])  # --help exits before ROS
    rclpy.init(args=argv)
    node = None
    try:
        node = PolicyExample()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # Ctrl-C shuts the context down from the signal handler; a callback still running
        # then fails to publish ("publisher's context is invalid"): that is the exit, not an error
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
