"""Sensor effects on rendered uint8 RGB images: exposure/white balance, vignetting, defocus or
motion blur, signal-dependent Gaussian noise, JPEG compression. Each is drawn per view with
probability 1/2 from the given generator; at least one is applied. Geometry is untouched."""

import cv2
import numpy as np

EFFECTS = ('exposure', 'vignette', 'blur', 'noise', 'jpeg')


def _exposure(x, rng):
    stops = rng.choice([-1.0, 1.0]) * rng.uniform(0.15, 0.75)  # at least ~15 % brighter/darker
    lin = x ** 2.2 * np.exp(stops) * np.exp(rng.normal(0, 0.06, 3))
    return np.clip(lin, 0, 1) ** (1 / 2.2)


def _vignette(x, rng):
    h, w = x.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    f = rng.uniform(0.6, 1.4) * max(h, w)
    r2 = ((u - (w - 1) / 2) ** 2 + (v - (h - 1) / 2) ** 2) / f ** 2
    return x * ((1.0 + r2) ** -2)[..., None]


def _blur(x, rng):
    if rng.uniform() < 0.5:  # defocus: a disk
        r = rng.uniform(1.0, 3.0)
        n = int(np.ceil(r)) * 2 + 1
        yy, xx = np.mgrid[:n, :n] - n // 2
        k = (xx ** 2 + yy ** 2 <= r * r).astype(np.float32)
    else:  # linear motion
        n = int(rng.integers(3, 10)) | 1
        k = np.zeros((n, n), np.float32)
        k[n // 2] = 1.0
        m = cv2.getRotationMatrix2D((n // 2, n // 2), rng.uniform(0, 180), 1.0)
        k = cv2.warpAffine(k, m, (n, n))
    return cv2.filter2D(x, -1, k / k.sum(), borderType=cv2.BORDER_REFLECT)


def _noise(x, rng):
    shot, read = rng.uniform(0.0005, 0.006), rng.uniform(0.0, 0.01)
    sigma = np.sqrt(shot * x + read ** 2)
    return x + sigma * rng.standard_normal(x.shape).astype(np.float32)


def _jpeg(img, rng):
    q = int(rng.integers(15, 80))
    ok, buf = cv2.imencode('.jpg', img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, q])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1]


def apply(img, rng, only=None):
    """Returns the degraded copy of img (H,W,3) uint8 RGB and the list of effect names.
    only: apply exactly these effects (names from EFFECTS) instead of drawing them."""
    if only is not None:
        chosen = [e for e in EFFECTS if e in only]
    else:
        chosen = [e for e in EFFECTS if rng.uniform() < 0.5]
        if not chosen:
            chosen = [EFFECTS[int(rng.integers(len(EFFECTS)))]]
    x = img.astype(np.float32) / 255.0
    for name, fn in (('exposure', _exposure), ('vignette', _vignette), ('blur', _blur),
                     ('noise', _noise)):
        if name in chosen:
            x = fn(x, rng).astype(np.float32)
    out = np.round(np.clip(x, 0, 1) * 255).astype(np.uint8)
    if 'jpeg' in chosen:
        out = np.ascontiguousarray(_jpeg(out, rng))
    return out, chosen
