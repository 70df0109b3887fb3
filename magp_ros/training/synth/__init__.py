"""Synthetic multi-view scenes with metric ground truth, deterministic by seed.

    from magp_ros.training.synth import sample_views, simulate_depth_sensor
    s = sample_views(seed=0, n_views=2, width=128, height=96, kind='tabletop')
    d = simulate_depth_sensor(s['depth'][0], s['rgb'][0], np.random.default_rng(0), 'realistic',
                              normal=s['normal'][0], K=s['K'][0])

World frame z up (REP 103); cameras OpenCV optical (x right, y down, z forward); metres.
"""

import numpy as np

from .raycast import render
from .rigs import RIGS, intrinsics, look_at, sample_rig
from .scenes import KINDS, Scene, sample_scene
from .sensor import MODES, simulate_depth_sensor

__all__ = ['sample_views', 'simulate_depth_sensor', 'render', 'sample_scene', 'sample_rig',
           'look_at', 'intrinsics', 'Scene', 'KINDS', 'MODES', 'RIGS']


def sample_views(seed, n_views, width, height, kind=None, *, rgb_noise=0.0):
    """Render `n_views` views of a random scene; same seed -> identical arrays.

    Returns dict: rgb (V,H,W,3) uint8, depth (V,H,W) float32 z-depth metres (finite, > 0),
    normal (V,H,W,3) float32 camera-frame unit normals, K (V,3,3), cam_to_world (V,4,4)
    float64, kind, rig, scale (metres), objects (list of dict name/shape/centre/size/dims/yaw,
    world frame, size = axis-aligned extent), object_id (V,H,W) int16 (-1 = not an object).
    `rgb_noise` adds Gaussian sensor noise with that std in 0..255 units.

    kind: 'tabletop', 'bin', 'shelf', 'room' or None (drawn from the seed). scale: table
    width (tabletop, bin), shelf width (shelf), sqrt of the floor area (room).
    rig: 'head', 'wrist' (1 view or a moving wrist), 'head+wrist', 'stereo' (2 views),
    'stereo+wrist', 'ring'. Stereo pairs are views 0 (left) and 1 (right, offset along
    camera 0's +x), same K and rotation. Every view looks into the region view 0 sees.
    """
    if int(width) < 1 or int(height) < 1:
        raise ValueError(f'width and height must be positive, got {width}x{height}')
    rng = np.random.default_rng(seed)
    scene = sample_scene(rng, kind)
    K, T, rig = sample_rig(rng, scene, n_views, width, height)
    views = [render(scene, K[i], T[i], width, height, rng=rng, rgb_noise=rgb_noise)
             for i in range(len(K))]
    out = {key: np.stack([v[key] for v in views]) for key in ('rgb', 'depth', 'normal',
                                                               'object_id')}
    out.update(K=K, cam_to_world=T, kind=scene.kind, rig=rig, scale=scene.scale,
               objects=[dict(o) for o in scene.objects])
    return out
