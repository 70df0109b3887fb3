"""4x4 homogeneous transforms <-> geometry_msgs Pose, PoseStamped, Transform, TransformStamped.

Right-handed rotation matrices, Hamilton quaternions (x, y, z, w) as ROS uses them,
normalised, with w >= 0.
"""

from __future__ import annotations

import numpy as np

from .classes import coerce_header, msg_class, msgtype_of, _is_typestore
from .errors import MessageFormatError

_KINDS = ('geometry_msgs/msg/Pose', 'geometry_msgs/msg/PoseStamped',
          'geometry_msgs/msg/Transform', 'geometry_msgs/msg/TransformStamped')


def rotation_to_quaternion(R) -> np.ndarray:
    """(x, y, z, w), unit norm, w >= 0, of a proper rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    t = R[0, 0] + R[1, 1] + R[2, 2]
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def quaternion_to_rotation(q) -> np.ndarray:
    """3x3 rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _check_transform(T) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape not in ((4, 4), (3, 4)) or not np.all(np.isfinite(T)):
        raise ValueError(f'T must be a finite 4x4 (or 3x4) matrix, got shape {T.shape}')
    if T.shape == (4, 4) and not np.allclose(T[3], (0, 0, 0, 1), atol=1e-9):
        raise ValueError(f'T bottom row is {T[3].tolist()}, expected [0, 0, 0, 1]')
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
        raise ValueError('T[:3, :3] is not a right-handed rotation (orthonormal, det +1)')
    return T


def matrix_to_pose(T, cls=None, header=None, child_frame_id: str = ''):
    """geometry_msgs Pose (default), PoseStamped, Transform or TransformStamped of
    class ``cls`` (rclpy or rosbags; a Typestore gives its Pose) from a 4x4 transform.
    ``header`` / ``child_frame_id`` fill the stamped kinds."""
    T = _check_transform(T)
    if cls is None or _is_typestore(cls):
        cls = msg_class(cls, 'geometry_msgs/msg/Pose')
    kind = msgtype_of(cls)
    if kind not in _KINDS:
        raise TypeError(f'cls is {kind}, expected one of {", ".join(_KINDS)}')
    q = rotation_to_quaternion(T[:3, :3])
    t = T[:3, 3]
    Quaternion = msg_class(cls, 'geometry_msgs/msg/Quaternion')
    quat = Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
    if kind.endswith('Pose') or kind.endswith('PoseStamped'):
        Point = msg_class(cls, 'geometry_msgs/msg/Point')
        pose = msg_class(cls, 'geometry_msgs/msg/Pose')(
            position=Point(x=float(t[0]), y=float(t[1]), z=float(t[2])), orientation=quat)
        if kind.endswith('Pose'):
            return pose
        return cls(header=coerce_header(header, cls), pose=pose)
    Vector3 = msg_class(cls, 'geometry_msgs/msg/Vector3')
    tf = msg_class(cls, 'geometry_msgs/msg/Transform')(
        translation=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])), rotation=quat)
    if kind.endswith('Transform'):
        return tf
    return cls(header=coerce_header(header, cls), child_frame_id=str(child_frame_id), transform=tf)


def pose_to_matrix(msg) -> np.ndarray:
    """4x4 float64 transform from a Pose, PoseStamped, Transform, TransformStamped
    (or anything nesting a ``pose``, e.g. PoseWithCovarianceStamped). The quaternion
    is normalised; a zero or non-finite one raises MessageFormatError."""
    while True:
        if hasattr(msg, 'position') and hasattr(msg, 'orientation'):
            t, q, what = msg.position, msg.orientation, 'orientation'
            break
        if hasattr(msg, 'translation') and hasattr(msg, 'rotation'):
            t, q, what = msg.translation, msg.rotation, 'rotation'
            break
        if hasattr(msg, 'transform'):
            msg = msg.transform
        elif hasattr(msg, 'pose'):
            msg = msg.pose
        else:
            raise TypeError(f'{type(msg).__name__} is not a pose or transform message')
    qv = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    tv = np.array([t.x, t.y, t.z], dtype=np.float64)
    # Scaled first: the norm of (1e200, 1e200, 0, 0) overflows to inf and would give identity.
    m = np.abs(qv).max()
    ok = bool(np.all(np.isfinite(qv)) and m > 0)
    u = qv / m if ok else qv
    with np.errstate(over='ignore'):  # |q| of (1e308, 1.7e308, ..) is inf: big enough
        big_enough = ok and m * np.linalg.norm(u) > 1e-12
    if not big_enough:
        raise MessageFormatError(f'{what} is {qv.tolist()}, expected a finite non-zero quaternion')
    if not np.all(np.isfinite(tv)):
        raise MessageFormatError(f'translation is {tv.tolist()}, expected finite values')
    T = np.eye(4)
    T[:3, :3] = quaternion_to_rotation(u / np.linalg.norm(u))
    T[:3, 3] = tv
    return T
