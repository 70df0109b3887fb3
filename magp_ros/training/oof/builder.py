"""Scene assembly helpers shared by the indoor and outdoor layouts."""

import numpy as np

from .geometry import BOX, CYLINDER, RECT, SPHERE, Geometry, frame, rot_y, rot_z
from .materials import hsv, make, random_material
from .render import Scene


def loguniform(rng, lo, hi):
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


class Builder:
    """Collects primitives, materials, lights and camera targets for one scene.

    lowtex: a scene-wide flag turning most patterned materials into near-uniform ones."""

    def __init__(self, rng, kind):
        self.rng = rng
        self.kind = kind
        self.geo = Geometry()
        self.mats = []
        self.targets = []
        self.lights = []
        self.lowtex = rng.uniform() < 0.2

    # materials
    def mat(self, m):
        if self.lowtex and m.pattern not in ('plain', 'lowtex') and self.rng.uniform() < 0.75:
            m.pattern = 'lowtex'
        self.mats.append(m)
        return len(self.mats) - 1

    def rmat(self, **kw):
        return self.mat(random_material(self.rng, **kw))

    def plain(self, rgb, pattern='plain', gloss=0.0):
        return self.mat(make(self.rng, pattern, rgb, gloss=gloss))

    # primitives
    def box(self, c, h, yaw=0.0, mat=0):
        return self.geo.add(BOX, c, h, rot_z(yaw), mat)

    def cyl(self, c, r, hz, mat=0, rot=None):
        return self.geo.add(CYLINDER, c, (r, r, hz), rot, mat)

    def lying_cyl(self, c, r, hz, yaw, mat=0):
        """Cylinder with its axis horizontal, along world direction (cos yaw, sin yaw, 0)."""
        return self.cyl(c, r, hz, mat, rot_z(yaw) @ rot_y(np.pi / 2))

    def sphere(self, c, r, mat=0):
        return self.geo.add(SPHERE, c, (r, r, r), None, mat)

    def rect(self, c, normal, xdir, hx, hy, mat=0):
        return self.geo.add(RECT, c, (hx, hy, 0.0), frame(normal, xdir), mat)

    def target(self, p, radius, normal=None):
        n = None if normal is None else np.asarray(normal, float)
        self.targets.append((np.asarray(p, float), float(radius), n))

    def room(self, lo, hi, floor, walls, ceiling):
        """Floor, ceiling and four inward-facing walls of the box lo..hi; walls: 4 material
        indices for the -x, +x, -y, +y walls."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        c = (lo + hi) / 2
        h = (hi - lo) / 2
        self.rect((c[0], c[1], lo[2]), (0, 0, 1), (1, 0, 0), h[0], h[1], floor)
        self.rect((c[0], c[1], hi[2]), (0, 0, -1), (1, 0, 0), h[0], h[1], ceiling)
        self.rect((lo[0], c[1], c[2]), (1, 0, 0), (0, 1, 0), h[1], h[2], walls[0])
        self.rect((hi[0], c[1], c[2]), (-1, 0, 0), (0, 1, 0), h[1], h[2], walls[1])
        self.rect((c[0], lo[1], c[2]), (0, 1, 0), (1, 0, 0), h[0], h[2], walls[2])
        self.rect((c[0], hi[1], c[2]), (0, -1, 0), (1, 0, 0), h[0], h[2], walls[3])

    # lights
    def point_light(self, pos, power, warmth=None):
        hue = self.rng.uniform(0.05, 0.6) if warmth is None else warmth
        col = hsv(hue, self.rng.uniform(0.0, 0.25), 1.0)
        self.lights.append({'type': 'point', 'pos': np.asarray(pos, float),
                            'color': col * power, 'shadow': True})

    def dir_light(self, elev_deg, power, shadow, az=None):
        az = self.rng.uniform(0, 2 * np.pi) if az is None else az
        el = np.radians(elev_deg)
        d = -np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        col = hsv(self.rng.uniform(0.06, 0.14), self.rng.uniform(0.0, 0.3), 1.0)
        self.lights.append({'type': 'dir', 'dir': d, 'color': col * power, 'shadow': shadow})

    def finish(self, free_lo, free_hi, elev_deg, dist, ambient, sky=None):
        return Scene(kind=self.kind, geo=self.geo, mats=self.mats, lights=self.lights,
                     ambient=np.asarray(ambient, float), free_lo=np.asarray(free_lo, float),
                     free_hi=np.asarray(free_hi, float), targets=self.targets, sky=sky,
                     elev_deg=tuple(elev_deg), dist=tuple(dist))


def scatter(rng, placed, n, sample_xy, radius_of, max_tries=25):
    """Rejection placement on a plane: yields (x, y, r) for up to n footprints of radius
    radius_of(i) from sample_xy() that overlap none in `placed` (list of (x, y, r), extended)."""
    for i in range(n):
        r = radius_of(i)
        for _ in range(max_tries):
            x, y = sample_xy()
            if all(np.hypot(x - px, y - py) > r + pr for px, py, pr in placed):
                placed.append((x, y, r))
                yield i, x, y, r
                break
