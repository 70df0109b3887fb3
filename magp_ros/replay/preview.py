"""A preview image of a replay: each camera's image and depth, and a top view of the cloud."""

import pathlib

import numpy as np

from magp_ros.replay.bag_input import NS
from magp_ros.replay.bag_output import INCOMPLETE_SUFFIX


# =============================================================================================
# Preview image
# =============================================================================================

class Preview:
    """Colour | predicted depth per camera, and a top view of the fused cloud, as one PNG."""

    def __init__(self, target_index, world_frame='world'):
        self.target = max(0, int(target_index))
        self.world_frame = world_frame.lstrip('/')
        self.data = None
        self.index = -1

    def offer(self, index, input_set, result):
        if self.data is not None and index > self.target:
            return
        import msg_adapters
        out = dict(result)
        views = []
        for cam in input_set.cameras:
            rgb = np.array(msg_adapters.image_to_rgb(cam.image))
            depth = np.array(msg_adapters.depth_to_metres(out[f'{cam.name}/magp/depth']))
            K = msg_adapters.camera_info_to_intrinsics(out[f'{cam.name}/magp/camera_info'])[0]
            views.append((cam.name, rgb, depth, K))
        poses = out['magp/poses']
        Ts = [msg_adapters.pose_to_matrix(p) for p in poses.poses]
        self.data = (input_set.stamp_ns, views, Ts, poses.header.frame_id)
        self.index = index

    def write(self, path, caption='', t0_ns=0):
        import cv2
        from magp_ros.engine.geometry import backproject
        if self.data is None:
            return False
        stamp, views, Ts, frame = self.data
        th, tw = 240, 320
        rows = []
        pts, cols = [], []
        for (name, rgb, d, K), T in zip(views, Ts):
            ok = np.isfinite(d) & (d > 0)
            # Per camera range: a wrist camera at 0.3 m and a head camera at 2 m both show.
            lo, hi = np.percentile(d[ok], [2, 98]) if ok.any() else (0.0, 1.0)
            hi = max(hi, lo + 1e-3)
            norm = np.clip((np.nan_to_num(d, nan=hi) - lo) / (hi - lo), 0, 1)
            dv = cv2.applyColorMap((255 * (1 - norm)).astype(np.uint8), cv2.COLORMAP_TURBO)
            dv[~ok] = 0
            colour = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
            if colour.shape[:2] != d.shape:
                colour = cv2.resize(colour, (d.shape[1], d.shape[0]))
            row = np.hstack([cv2.resize(colour, (tw, th)), cv2.resize(dv, (tw, th))])
            _label(row, f'{name}: colour', 6, 18)
            _label(row, f'predicted depth {lo:.2f}-{hi:.2f} m', tw + 6, 18)
            rows.append(row)
            P = backproject(np.where(ok, d, 0.0), K, T, np.float64)[ok]
            pts.append(P[::2])
            cols.append(colour[ok][::2])
        left = np.vstack(rows)
        top = _top_view(np.concatenate(pts), np.concatenate(cols), Ts, left.shape[0],
                        z_up=frame.lstrip('/') == self.world_frame)
        _label(top, f'fused cloud, top view ({frame})', 6, 18)
        img = np.hstack([left, top])
        text = f'set at {(stamp - t0_ns) / NS:.3f} s' + (f'   {caption}' if caption else '')
        bar = np.full((26, img.shape[1], 3), 32, np.uint8)
        _label(bar, text, 6, 18)
        img = np.vstack([img, bar])
        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        ok, buf = cv2.imencode('.png', img)
        if not ok:
            raise ValueError(f'could not encode {path}')
        tmp = path.with_name(path.name + INCOMPLETE_SUFFIX)
        tmp.write_bytes(buf.tobytes())
        tmp.replace(path)
        return True


def _label(img, text, x, y):
    import cv2
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.42
    (w, h), base = cv2.getTextSize(text, font, scale, 1)
    x0, y0 = max(0, x - 3), max(0, y - h - 4)
    img[y0:y + base + 2, x0:x + w + 3] //= 3  # darken behind the text so it reads anywhere
    cv2.putText(img, text, (x, y), font, scale, (255, 255, 255), 1, cv2.LINE_AA)


def _top_view(points, colours, Ts, size, z_up=True):
    """Orthographic view from above (world z up), highest point per pixel; cameras marked."""
    import cv2
    img = np.full((size, size, 3), 24, np.uint8)
    ok = np.isfinite(points).all(axis=1)
    points, colours = points[ok], colours[ok]
    if not len(points):
        return img
    if z_up:
        a, b, h = points[:, 0], points[:, 1], points[:, 2]
        cams = [(T[0, 3], T[1, 3]) for T in Ts]
    else:  # optical frame: x right, z forward, -y up
        a, b, h = points[:, 0], points[:, 2], -points[:, 1]
        cams = [(T[0, 3], T[2, 3]) for T in Ts]
    lo = np.percentile(np.stack([a, b], 1), 1, axis=0)
    hi = np.percentile(np.stack([a, b], 1), 99, axis=0)
    ca, cb = np.array(cams).T
    lo = np.minimum(lo, [ca.min(), cb.min()])
    hi = np.maximum(hi, [ca.max(), cb.max()])
    span = float(max(hi - lo)) * 1.08 + 1e-6
    mid = (lo + hi) / 2
    scale = (size - 1) / span

    def px(u, v):
        return ((u - mid[0]) * scale + size / 2, size / 2 - (v - mid[1]) * scale)

    x, y = px(a, b)
    x, y = np.round(x).astype(np.int64), np.round(y).astype(np.int64)
    inside = (x >= 0) & (x < size) & (y >= 0) & (y < size)
    x, y, h, c = x[inside], y[inside], h[inside], colours[inside]
    order = np.lexsort((h, y * size + x))  # by pixel, then height: keep the highest
    key = (y * size + x)[order]
    last = np.r_[key[1:] != key[:-1], True]
    sel = order[last]
    img[y[sel], x[sel]] = c[sel]
    for i, (u, v) in enumerate(cams):
        cx, cy = px(u, v)
        cv2.circle(img, (int(cx), int(cy)), 5, (0, 255, 255), 2)
        _label(img, str(i), int(cx) + 7, int(cy) + 5)
    return img
