"""Render a Scene through a pinhole camera: z-depth and shaded RGB.

Camera: K (3x3, OpenCV, pixel centres at integer coordinates), cam_to_world (4x4, optical frame
x right, y down, z forward). Rays are d = R K^-1 [u, v, 1]: the camera-frame z of d is 1, so the
hit parameter t is the z-depth. Shading is Lambertian under an ambient term, directional lights
and point lights (inverse-square falloff), each with cast shadows, plus an optional Blinn
highlight for glossy materials. Misses show the sky (outdoor) and have depth inf.
"""

from dataclasses import dataclass, field

import numpy as np

from .geometry import Geometry, cast, surface
from .materials import albedo


@dataclass
class Scene:
    kind: str
    geo: Geometry
    mats: list
    lights: list  # dicts: {'type': 'dir', 'dir': (3,), 'color': (3,)} or {'type': 'point',
    #               'pos': (3,), 'color': (3,) (intensity at 1 m)}; optional 'shadow': bool
    ambient: np.ndarray
    free_lo: np.ndarray  # box in which cameras may be placed
    free_hi: np.ndarray
    targets: list = field(default_factory=list)  # (point, radius, facing normal or None)
    sky: tuple | None = None  # (horizon rgb, zenith rgb) or None for a closed scene
    exposure: float = 1.0
    elev_deg: tuple = (0.0, 45.0)  # elevation range of camera-from-target directions
    dist: tuple = (0.8, 3.0)  # camera-to-target distances for the scene's own viewpoints


def rays(K, cam_to_world, height, width, step=1, tile=32):
    """World ray directions (N,3) (camera z component 1) for the pixel grid (every `step`-th
    pixel), in tile order (tile x tile blocks, so that cast's chunks are coherent), the grid
    shape and the flat row-major index of each ray."""
    v, u = np.mgrid[0:height:step, 0:width:step]
    key = (v // tile * ((width + tile - 1) // tile) + u // tile) * tile * tile + \
        (v % tile) * tile + u % tile
    order = np.argsort(key.ravel(), kind='stable')
    pix = np.stack([u.ravel()[order], v.ravel()[order], np.ones(u.size)], 1).astype(float)
    d_cam = pix @ np.linalg.inv(K).T
    return d_cam @ np.asarray(cam_to_world)[:3, :3].T, u.shape, order


def depth_only(scene, K, cam_to_world, height, width, step=1):
    d, shape, order = rays(K, cam_to_world, height, width, step)
    t, _ = cast(scene.geo, np.asarray(cam_to_world)[:3, 3], d)
    out = np.empty(t.size)
    out[order] = t
    return out.reshape(shape)


def _shadow_vis(scene, pts, nrm, light):
    """Irradiance factor (N,) of `light` at points pts (N,3) with normals nrm: cos term,
    falloff and cast shadow; and the unit directions to the light (N,3). Point-light shadow
    rays are cast from the light (a shared origin) to the points."""
    if light['type'] == 'dir':
        to_l = -np.asarray(light['dir'], float)
        to_l = to_l / np.linalg.norm(to_l)
        ndl = np.maximum(nrm @ to_l, 0.0)
        falloff = np.ones(len(pts))
        to_l = np.broadcast_to(to_l, pts.shape)
    else:
        pos = np.asarray(light['pos'], float)
        vec = pos - pts
        dist = np.linalg.norm(vec, axis=1)
        to_l = vec / np.maximum(dist, 1e-9)[:, None]
        ndl = np.maximum((nrm * to_l).sum(1), 0.0)
        falloff = 1.0 / np.maximum(dist, 0.2) ** 2
    vis = np.zeros(len(pts))
    lit = ndl > 0
    if not light.get('shadow', True):
        vis[:] = 1.0
    elif lit.any() and light['type'] == 'dir':
        t, _ = cast(scene.geo, pts[lit] + nrm[lit] * 2e-3, to_l[0])
        vis[lit] = np.isinf(t)
    elif lit.any():
        q = pts[lit] + nrm[lit] * 2e-3
        t, _ = cast(scene.geo, pos, q - pos)  # t = 1 at the point
        vis[lit] = t >= 1.0 - 1e-3 / np.maximum(dist[lit], 1e-3)
    return vis * ndl * falloff, to_l


def render(scene, K, cam_to_world, height, width, step=1, raw=False):
    """Returns rgb (H,W,3) uint8 (sRGB) and depth (H,W) float32 (metres, inf = no hit).
    raw: return the linear radiance (H,W,3) before exposure instead of rgb."""
    T = np.asarray(cam_to_world, float)
    d, shape, order = rays(K, T, height, width, step)
    eye = T[:3, 3]
    t, idx = cast(scene.geo, eye, d)
    hit = idx >= 0
    col = np.zeros((len(d), 3))
    if scene.sky is not None:
        dn = d[~hit] / np.linalg.norm(d[~hit], axis=1, keepdims=True)
        a = np.clip(dn[:, 2], 0.0, 1.0)[:, None] ** 0.6
        col[~hit] = (1 - a) * np.asarray(scene.sky[0]) + a * np.asarray(scene.sky[1])
    if hit.any():
        geo = scene.geo
        ih = idx[hit]
        dh = d[hit]
        pts = eye + t[hit, None] * dh
        nrm, pl, nl = surface(geo, ih, pts, dh)
        alb = np.zeros((len(ih), 3))
        gloss = np.zeros(len(ih))
        mids = geo.M[ih]
        for m in np.unique(mids):
            sel = mids == m
            mat = scene.mats[m]
            alb[sel] = albedo(mat, geo.S[ih[sel]], pl[sel], nl[sel], geo.H[ih[sel]])
            gloss[sel] = mat.gloss
        view = -dh / np.linalg.norm(dh, axis=1, keepdims=True)
        shade = np.broadcast_to(np.asarray(scene.ambient, float), alb.shape).copy()
        spec = np.zeros_like(alb)
        for light in scene.lights:
            e, to_l = _shadow_vis(scene, pts, nrm, light)
            c = np.asarray(light['color'], float)
            shade += e[:, None] * c
            if gloss.any():
                hv = to_l + view
                hv /= np.maximum(np.linalg.norm(hv, axis=1, keepdims=True), 1e-9)
                s = np.maximum((nrm * hv).sum(1), 0.0) ** 40 * gloss
                spec += (s * e)[:, None] * c
        col[hit] = alb * shade + spec
    flat_col = np.empty_like(col)
    flat_col[order] = col
    depth = np.empty(t.size, np.float32)
    depth[order] = t
    depth = depth.reshape(shape)
    if raw:
        return flat_col.reshape(*shape, 3), depth
    col = flat_col * scene.exposure
    col = col / (1.0 + 0.25 * col)  # soft shoulder instead of hard clipping
    srgb = np.clip(col, 0.0, 1.0) ** (1 / 2.2)
    return np.round(srgb * 255).astype(np.uint8).reshape(*shape, 3), depth
