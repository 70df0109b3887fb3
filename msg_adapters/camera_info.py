"""sensor_msgs/CameraInfo <-> intrinsics.

Binning and ROI are applied the way image_geometry's PinholeCameraModel does: the
ROI offset is subtracted from the principal point first (ROI is in full-resolution
pixels), then fx, cx (fy, cy) are divided by binning_x (binning_y). Binning 0 means
1; an all-zero ROI means the full image. The result describes the image actually
published with this CameraInfo: (roi.width or width) // binning_x pixels wide.
"""

from __future__ import annotations

import numpy as np

from .classes import build, coerce_header, msg_class, resolve_target, uint_field
from .errors import MessageFormatError

_DEFAULT_D = {'plumb_bob': 5, 'rational_polynomial': 8, 'equidistant': 4}


def _matrix(values, n: int, rows: int, name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64).reshape(-1)
    if arr.size != n:
        raise MessageFormatError(f'CameraInfo.{name} has {arr.size} values, expected {n}')
    return arr.reshape(rows, n // rows).copy()


def _reduced(msg):
    """K, P adjusted for binning and ROI, and the reduced image (width, height)."""
    K = _matrix(msg.k, 9, 3, 'k')
    P = _matrix(msg.p, 12, 3, 'p')
    full_w, full_h = uint_field(msg.width, 'CameraInfo.width'), uint_field(msg.height, 'CameraInfo.height')
    if full_w <= 0 or full_h <= 0:
        raise MessageFormatError(
            f'CameraInfo.width x height is {full_w} x {full_h}, expected > 0 (uncalibrated?)')
    bx = uint_field(msg.binning_x, 'CameraInfo.binning_x') or 1
    by = uint_field(msg.binning_y, 'CameraInfo.binning_y') or 1
    roi = msg.roi
    x0, y0, rw, rh = (uint_field(getattr(roi, n), f'CameraInfo.roi.{n}')
                      for n in ('x_offset', 'y_offset', 'width', 'height'))
    if x0 == 0 and y0 == 0 and rw == 0 and rh == 0:
        rw, rh = full_w, full_h
    if rw <= 0 or rh <= 0 or x0 + rw > full_w or y0 + rh > full_h:
        raise MessageFormatError(
            f'CameraInfo.roi is x_offset={x0} y_offset={y0} width={rw} height={rh}, expected a '
            f'non-empty region inside the {full_w} x {full_h} image (or all zeros)')
    K[0, 2] -= x0
    K[1, 2] -= y0
    P[0, 2] -= x0
    P[1, 2] -= y0
    # Same entries as image_geometry scales (fx, cx, and P's Tx; skew is left alone).
    if bx > 1:
        K[0, [0, 2]] *= 1.0 / bx
        P[0, [0, 2, 3]] *= 1.0 / bx
    if by > 1:
        K[1, [1, 2]] *= 1.0 / by
        P[1, [1, 2, 3]] *= 1.0 / by
    w, h = rw // bx, rh // by
    if w == 0 or h == 0:
        raise MessageFormatError(
            f'CameraInfo binning_x={bx} binning_y={by} leaves a {w} x {h} image from the '
            f'{rw} x {rh} region, expected >= 1 x 1')
    return K, P, w, h


def _check_focal(M, name: str) -> None:
    fx, fy, cx, cy = M[0, 0], M[1, 1], M[0, 2], M[1, 2]
    if not np.all(np.isfinite(M)):
        raise MessageFormatError(f'CameraInfo.{name} has NaN/Inf entries: {M.reshape(-1).tolist()}')
    if not (fx > 0 and fy > 0):
        raise MessageFormatError(
            f'CameraInfo.{name} has fx={fx}, fy={fy}, expected fx > 0 and fy > 0 '
            '(an all-zero matrix means the camera is uncalibrated)')
    if not np.allclose(M[2, :3], (0.0, 0.0, 1.0), atol=1e-9):
        raise MessageFormatError(f'CameraInfo.{name} third row is {M[2].tolist()}, expected [0, 0, 1, ...]')
    del cx, cy


def _check_size(w: int, h: int, image_size) -> None:
    if image_size is None:
        return
    iw, ih = (int(v) for v in image_size)
    if (iw, ih) != (w, h):
        raise MessageFormatError(
            f'CameraInfo describes a {w} x {h} image (width, height, after binning/ROI), '
            f'expected the image size {iw} x {ih}')


def camera_info_to_intrinsics(msg, image_size=None):
    """(K 3x3 float64, width, height, distortion_model, D float64 array).

    K and (width, height) are for the published image (binning and ROI applied).
    ``image_size``: (width, height) of the image used with it; a mismatch raises.
    Raises MessageFormatError for fx/fy <= 0, NaN/Inf, or bad sizes.
    """
    K, _, w, h = _reduced(msg)
    _check_focal(K, 'k')
    _check_size(w, h, image_size)
    D = np.asarray(msg.d, dtype=np.float64).reshape(-1).copy()
    if not np.all(np.isfinite(D)):
        raise MessageFormatError(f'CameraInfo.d has NaN/Inf entries: {D.tolist()}')
    return K, w, h, str(msg.distortion_model), D


def camera_info_to_projection(msg, image_size=None) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) of the projection matrix P, binning and ROI applied: the
    pinhole camera of the rectified image (what depth_image_proc projects with)."""
    _, P, w, h = _reduced(msg)
    _check_focal(P, 'p')
    _check_size(w, h, image_size)
    return float(P[0, 0]), float(P[1, 1]), float(P[0, 2]), float(P[1, 2])


def intrinsics_to_camera_info(K, width: int, height: int, header=None, cls=None, D=None,
                              distortion_model: str = 'plumb_bob', P=None):
    """sensor_msgs/CameraInfo of class ``cls`` (None: rclpy's) for a pinhole K.

    D defaults to zeros of the model's usual length, R to identity, P to [K | 0];
    no binning, full-image ROI.
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f'K must be a finite 3x3 matrix with fx, fy > 0, got {K.tolist()}')
    width, height = int(width), int(height)
    if width <= 0 or height <= 0:
        raise ValueError(f'width x height is {width} x {height}, expected > 0')
    if D is None:
        D = np.zeros(_DEFAULT_D.get(distortion_model, 0))
    D = np.asarray(D, dtype=np.float64).reshape(-1)
    if P is None:
        P = np.hstack([K, np.zeros((3, 1))])
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (3, 4):
        raise ValueError(f'P must be 3x4, got shape {P.shape}')
    target = resolve_target(cls, 'sensor_msgs/msg/CameraInfo')
    roi = msg_class(target, 'sensor_msgs/msg/RegionOfInterest')(
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return build(
        target,
        header=coerce_header(header, target),
        height=height, width=width, distortion_model=str(distortion_model),
        d=D.copy(), k=K.reshape(-1).copy(), r=np.eye(3).reshape(-1), p=P.reshape(-1).copy(),
        binning_x=0, binning_y=0, roi=roi)
