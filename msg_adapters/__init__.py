"""Exact, fast conversions between ROS 2 messages and numpy, for rclpy and rosbags
message objects alike (duck-typed on field names).

Readers accept either family. Builders take the target class ``cls``: None for
rclpy's class (imported on first use; importing msg_adapters imports no ROS), an
rclpy class, a rosbags class (``typestore.types['sensor_msgs/msg/Image']``) or a
rosbags Typestore. Nested classes come from the same family, see ``msg_class``.
sensor_msgs/CompressedImage (image_transport's compressed and compressedDepth) decode to
the same arrays as the raw images (``compressed``). Malformed messages raise ``MessageFormatError`` (a ValueError) naming the field and
the expected value; bad arrays given to builders raise ``ValueError``.
"""

from .camera_info import (camera_info_to_intrinsics, camera_info_to_projection,
                          intrinsics_to_camera_info)
from .classes import (MessageClasses, as_uint8, classes_like, family, field_names, make_header,
                      msg_class, msgtype_of, ns_to_stamp, stamp_to_ns, to_uint8_field)
from .compressed import (compressed_depth_to_metres, compressed_depth_to_numpy, compressed_to_rgb,
                         is_compressed, numpy_to_compressed_depth, numpy_to_compressed_image)
from .errors import MessageFormatError
from .image import ENCODINGS, depth_to_metres, encoding_info, image_to_numpy, image_to_rgb, numpy_to_image
from .pointcloud import (DATATYPES, depth_to_pointcloud2, fields_dtype, pointcloud2_to_numpy,
                         points_to_pointcloud2)
from .pose import matrix_to_pose, pose_to_matrix, quaternion_to_rotation, rotation_to_quaternion
from .tokens import TOKEN_FIELD, tokens_from_msg, tokens_to_msg

__all__ = [
    'MessageFormatError',
    'image_to_numpy', 'image_to_rgb', 'depth_to_metres', 'numpy_to_image', 'encoding_info',
    'ENCODINGS',
    'compressed_to_rgb', 'compressed_depth_to_metres', 'compressed_depth_to_numpy',
    'numpy_to_compressed_image', 'numpy_to_compressed_depth', 'is_compressed',
    'camera_info_to_intrinsics', 'camera_info_to_projection', 'intrinsics_to_camera_info',
    'points_to_pointcloud2', 'pointcloud2_to_numpy', 'depth_to_pointcloud2', 'fields_dtype',
    'DATATYPES',
    'matrix_to_pose', 'pose_to_matrix', 'rotation_to_quaternion', 'quaternion_to_rotation',
    'tokens_to_msg', 'tokens_from_msg', 'TOKEN_FIELD',
    'stamp_to_ns', 'ns_to_stamp', 'make_header',
    'msg_class', 'classes_like', 'MessageClasses', 'family', 'msgtype_of', 'field_names',
    'as_uint8', 'to_uint8_field',
]
