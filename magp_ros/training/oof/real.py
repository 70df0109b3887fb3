"""Real calibrated images: the Middlebury 2014 "Motorcycle" rectified stereo pair with
ground-truth disparity, as shipped inside the scikit-image wheel (no download at run time).

Source: scikit-image 0.26.0 (PyPI, BSD-3-Clause), files skimage/data/motorcycle_left.png,
motorcycle_right.png, motorcycle_disp.npz, read through skimage.data.stereo_motorcycle().
The data are the Middlebury 2014 stereo benchmark's Motorcycle scene by D. Scharstein,
H. Hirschmueller, Y. Kitajima, G. Krathwohl, N. Nesic, X. Wang and P. Westling ("High-resolution
stereo datasets with subpixel-accurate ground truth", GCPR 2014), redistributed by scikit-image;
cite that paper when reporting on it. Install with requirements-eval.txt (not a runtime need).

Calibration (from skimage's stereo_motorcycle docstring, i.e. Middlebury's calib.txt
cam0 = [3979.911 0 1244.772; 0 3979.911 1019.507; 0 0 1], doffs = 124.343, baseline =
193.001 mm, divided by the 4x down-sampling): f = 994.978 px, principal point (311.193,
254.877), doffs = 31.086 px, baseline 0.193001 m. skimage down-sampled with
downscale_local_mean (4x4 block means), whose pixel j covers original pixels 4j..4j+3, centred
at 4j + 1.5: in OpenCV's convention (pixel centres at integers) the principal point is
(c_orig - 1.5) / 4, which is what K below uses (0.375 px from the docstring's c_orig / 4).

The disparity map is on the left image's grid (left x - right x, checked photometrically; inf
where unknown): Z = f * B / (d + doffs). The right camera's cx is the left's + doffs. The
right view's depth is the left depth forward-warped (z-buffered, nearest pixel): NaN where
no left pixel lands.
"""

import cv2
import numpy as np

F = 994.978
CX0 = (1244.772 - 1.5) / 4
CY = (1019.507 - 1.5) / 4
DOFFS = 124.343 / 4
BASELINE_M = 0.193001
PACKAGE = 'scikit-image'
PACKAGE_VERSION = '0.26.0'


def _load():
    try:
        from skimage.data import stereo_motorcycle
    except ImportError as e:
        raise ImportError('scikit-image is needed for the Middlebury pair: '
                          'pip install -r requirements-eval.txt') from e
    left, right, disp = stereo_motorcycle()
    return np.asarray(left, np.uint8), np.asarray(right, np.uint8), np.asarray(disp, np.float64)


def _warp_depth(depth, K0, K1, baseline):
    """Forward-warp left z-depth into the right (rectified) view, keeping the nearest."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    ok = np.isfinite(depth)
    z = depth[ok]
    ur = (u[ok] - K0[0, 2]) * K1[0, 0] / K0[0, 0] + K1[0, 2] - K1[0, 0] * baseline / z
    ui = np.round(ur).astype(np.int64)
    vi = v[ok]
    inside = (ui >= 0) & (ui < w)
    out = np.full(h * w, np.inf)
    np.minimum.at(out, vi[inside] * w + ui[inside], z[inside])
    out[np.isinf(out)] = np.nan
    return out.reshape(h, w)


def middlebury_motorcycle(size=None):
    """The pair in generate()'s format: images (2,H,W,3) uint8, K (2,3,3), cam_to_world (2,4,4)
    (left = identity, right = +baseline along x), depth (2,H,W) float32 (NaN = unknown).
    size: optional (H, W) to resize to (K scaled in the pixel-centre convention, depth by
    nearest neighbour)."""
    left, right, disp = _load()
    K0 = np.array([[F, 0.0, CX0], [0.0, F, CY], [0.0, 0.0, 1.0]])
    K1 = K0.copy()
    K1[0, 2] += DOFFS
    with np.errstate(divide='ignore', invalid='ignore'):
        d0 = np.where(np.isfinite(disp) & (disp + DOFFS > 0), F * BASELINE_M / (disp + DOFFS),
                      np.nan)
    d1 = _warp_depth(d0, K0, K1, BASELINE_M)
    images, depth, K = [left, right], [d0, d1], [K0, K1]
    if size is not None:
        H, W = int(size[0]), int(size[1])
        h, w = d0.shape
        sx, sy = W / w, H / h
        images = [cv2.resize(im, (W, H), interpolation=cv2.INTER_AREA) for im in images]
        depth = [cv2.resize(d, (W, H), interpolation=cv2.INTER_NEAREST) for d in depth]
        K = [k.copy() for k in K]
        for k in K:
            k[0, 0] *= sx
            k[1, 1] *= sy
            k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
            k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
    T1 = np.eye(4)
    T1[0, 3] = BASELINE_M
    return {'images': np.stack(images), 'K': np.stack(K), 'cam_to_world': np.stack([np.eye(4), T1]),
            'depth': np.stack(depth).astype(np.float32), 'kind': 'middlebury-motorcycle',
            'rig': 'stereo', 'baseline_m': BASELINE_M,
            'baseline_over_depth': BASELINE_M / float(np.nanmedian(d0)), 'axis_angle_deg': 0.0,
            'source': f'{PACKAGE}=={PACKAGE_VERSION} skimage.data.stereo_motorcycle'}
