"""Procedural scenes at robot scales: tabletop, bin, shelf, room.

A scene is a set of analytic primitives (oriented boxes, vertical cylinders, spheres) inside an
axis-aligned enclosure (floor, walls, ceiling), so every camera ray hits something. Each
primitive carries a material whose texture is a function of the 3D point in the primitive's own
frame, so a surface point has the same colour in every view.

World frame: z up (REP 103), metres.
"""

from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

KINDS = ('tabletop', 'bin', 'shelf', 'room')

BOX, CYLINDER, SPHERE = 0, 1, 2
SHAPE_NAMES = {BOX: 'box', CYLINDER: 'cylinder', SPHERE: 'sphere'}

# Texture patterns (see render._texture).
NOISE, CHECKER, STRIPES, BLOBS, PLAIN = 0, 1, 2, 3, 4


@dataclass
class Materials:
    pattern: np.ndarray      # (M,) int
    freq: np.ndarray         # (M,) cycles per metre of the base pattern
    detail_freq: np.ndarray  # (M,) cycles per metre of the fine detail
    detail: np.ndarray       # (M,) amplitude of fine detail (relative)
    c0: np.ndarray           # (M,3) linear albedo
    c1: np.ndarray           # (M,3)
    seed: np.ndarray         # (M,) uint32 noise seed
    stripe_dir: np.ndarray   # (M,3) unit vector
    offset: np.ndarray       # (M,3) texture-space offset

    def __post_init__(self):
        # float32 copies for the per-pixel shading.
        # float32 copies, channel-major, for the per-pixel texture.
        self.c0f = np.ascontiguousarray(self.c0.T, np.float32)
        self.c1f = np.ascontiguousarray(self.c1.T, np.float32)
        self.offset32 = np.ascontiguousarray(self.offset.T, np.float32)
        self.stripe32 = np.ascontiguousarray(self.stripe_dir.T, np.float32)
        self.freq32 = self.freq.astype(np.float32)
        self.detail32 = self.detail_freq.astype(np.float32)
        self.detailf = self.detail.astype(np.float32)


@dataclass
class Scene:
    kind: str
    scale: float                 # typical size of the observed region, metres
    focus: np.ndarray            # (3,) point cameras look at
    focus_radius: float          # radius of the region of interest, metres
    room_lo: np.ndarray          # (3,) enclosure corners
    room_hi: np.ndarray
    wall_mat: np.ndarray         # (6,) material per enclosure face: -x,+x,-y,+y,floor,ceiling
    shape: np.ndarray            # (P,) BOX/CYLINDER/SPHERE
    centre: np.ndarray           # (P,3)
    rot: np.ndarray              # (P,3,3) world-from-local rotation
    half: np.ndarray             # (P,3) box half extents; cylinder (r,r,h/2); sphere (r,r,r)
    mat: np.ndarray              # (P,) material index
    obj: np.ndarray              # (P,) index into objects, -1 for static structure
    materials: Materials
    objects: list                # dicts: name, shape, centre, size (world AABB), dims, yaw
    light_dir: np.ndarray        # (3,) unit vector towards the light
    ambient: float
    diffuse: float
    cam: dict = field(default_factory=dict)  # camera placement ranges for sample_rig
    shadow: object = field(default=None, repr=False)  # light's depth map, built on first render

    @property
    def aabb(self):
        """World axis-aligned bounds (lo, hi) of every primitive, (P,3) each."""
        ext = np.abs(self.rot) @ self.half[:, :, None]
        ext = ext[:, :, 0]
        cyl = self.shape == CYLINDER
        # A vertical cylinder's footprint does not depend on its yaw.
        ext[cyl] = self.half[cyl]
        return self.centre - ext, self.centre + ext


def _yaw(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _hsv(h, s, v):
    h = (h % 1.0) * 6.0
    i = int(h)
    f = h - i
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    return np.array([(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i % 6])


class _Builder:
    """Collects primitives and materials while a scene is being laid out."""

    def __init__(self, rng, scale):
        self.rng = rng
        self.scale = scale
        self.prims = []
        self.mats = []
        self.objects = []

    def material(self, low_texture=None, dark=None, feature=None):
        """A random material; `feature` is the base texture feature size in metres."""
        rng = self.rng
        if feature is None:
            feature = self.scale * np.exp(rng.uniform(np.log(0.015), np.log(0.2)))
        if low_texture is None:
            low_texture = rng.random() < 0.12
        if dark is None:
            dark = rng.random() < 0.08
        pattern = PLAIN if low_texture else int(rng.choice(4, p=[0.35, 0.2, 0.15, 0.3]))
        h = rng.random()
        s = rng.uniform(0.1, 0.9)
        v = rng.uniform(0.03, 0.1) if dark else rng.uniform(0.25, 0.95)
        c0 = _hsv(h, s, v)
        if rng.random() < 0.3:
            c1 = _hsv(h + rng.uniform(0.3, 0.7), rng.uniform(0.1, 0.9), v * rng.uniform(0.5, 1.2))
        else:
            c1 = _hsv(h + rng.uniform(-0.08, 0.08), s * rng.uniform(0.5, 1.0),
                      v * rng.uniform(0.3, 0.8))
        d = rng.normal(size=3)
        self.mats.append(dict(
            pattern=pattern, freq=1.0 / feature,
            # Fine detail a few pixels across at typical viewing distance.
            detail_freq=1.0 / (self.scale * rng.uniform(0.006, 0.02)),
            detail=rng.uniform(0.02, 0.08) if low_texture else rng.uniform(0.1, 0.35),
            c0=np.clip(c0, 0.0, 1.0), c1=np.clip(c1, 0.0, 1.0),
            seed=int(rng.integers(0, 2**31)), stripe_dir=d / np.linalg.norm(d),
            offset=rng.uniform(0.0, 100.0, 3)))
        return len(self.mats) - 1

    def add(self, shape, centre, half, yaw=0.0, mat=None, name=None):
        """Add a primitive; with `name` it is a movable object listed in `objects`."""
        if mat is None:
            mat = self.material()
        rot = _yaw(yaw)
        half = np.asarray(half, float)
        centre = np.asarray(centre, float)
        obj = -1
        if name is not None:
            obj = len(self.objects)
            ext = np.abs(rot) @ half if shape == BOX else half
            self.objects.append(dict(
                name=f'{name}_{obj}', shape=SHAPE_NAMES[shape], centre=centre.copy(),
                size=2.0 * ext, dims=2.0 * half, yaw=float(yaw)))
        self.prims.append((shape, centre, rot, half, mat, obj))
        return obj

    def inside(self, p, margin=0.0):
        """True if p lies inside (or within margin of) a primitive added so far."""
        if not self.prims:
            return False
        view = SimpleNamespace(shape=np.array([x[0] for x in self.prims]),
                               centre=np.array([x[1] for x in self.prims]),
                               rot=np.array([x[2] for x in self.prims]),
                               half=np.array([x[3] for x in self.prims]))
        return inside_any(view, np.asarray(p, float), margin)

    def build(self, kind, focus, focus_radius, room_lo, room_hi, cam):
        rng = self.rng
        wall_mat = np.array([self.material(feature=self.scale * rng.uniform(0.05, 0.5))
                             for _ in range(6)])
        m = self.mats
        mats = Materials(
            pattern=np.array([x['pattern'] for x in m], np.int64),
            freq=np.array([x['freq'] for x in m]),
            detail_freq=np.array([x['detail_freq'] for x in m]),
            detail=np.array([x['detail'] for x in m]),
            c0=np.array([x['c0'] for x in m]), c1=np.array([x['c1'] for x in m]),
            seed=np.array([x['seed'] for x in m], np.uint32),
            stripe_dir=np.array([x['stripe_dir'] for x in m]),
            offset=np.array([x['offset'] for x in m]))
        p = self.prims
        el = rng.uniform(np.radians(35), np.radians(80))
        az = rng.uniform(0, 2 * np.pi)
        light = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        return Scene(
            kind=kind, scale=float(self.scale), focus=np.asarray(focus, float),
            focus_radius=float(focus_radius), room_lo=np.asarray(room_lo, float),
            room_hi=np.asarray(room_hi, float), wall_mat=wall_mat,
            shape=np.array([x[0] for x in p], np.int64).reshape(-1),
            centre=np.array([x[1] for x in p], float).reshape(-1, 3),
            rot=np.array([x[2] for x in p], float).reshape(-1, 3, 3),
            half=np.array([x[3] for x in p], float).reshape(-1, 3),
            mat=np.array([x[4] for x in p], np.int64).reshape(-1),
            obj=np.array([x[5] for x in p], np.int64).reshape(-1),
            materials=mats, objects=self.objects, light_dir=light,
            ambient=float(rng.uniform(0.2, 0.45)), diffuse=float(rng.uniform(0.5, 0.85)),
            cam=cam)


def _loguniform(rng, lo, hi, size=None):
    return np.exp(rng.uniform(np.log(lo), np.log(hi), size))


def _random_object(rng, smin, smax):
    """(shape, half extents, name) of a random small object with sizes in [smin, smax] m."""
    shape = int(rng.choice(3, p=[0.5, 0.3, 0.2]))
    if shape == BOX:
        half = _loguniform(rng, smin, smax, 3) / 2
    elif shape == CYLINDER:
        r = _loguniform(rng, smin, smax * 0.7) / 2
        half = np.array([r, r, _loguniform(rng, smin, smax) / 2])
    else:
        r = _loguniform(rng, smin, smax * 0.7) / 2
        half = np.array([r, r, r])
    return shape, half, SHAPE_NAMES[shape]


def _scatter(b, rng, n, lo, hi, z, smin, smax, placed=None, max_tries=30):
    """Place up to n random objects resting on the plane z inside the xy rectangle lo..hi."""
    placed = [] if placed is None else placed
    for _ in range(n):
        shape, half, name = _random_object(rng, smin, smax)
        # Footprint circle radius, so any yaw fits.
        rad = float(np.hypot(half[0], half[1])) if shape == BOX else float(half[0])
        if 2 * rad > min(hi[0] - lo[0], hi[1] - lo[1]):
            continue
        for _ in range(max_tries):
            xy = rng.uniform(np.asarray(lo) + rad, np.asarray(hi) - rad)
            if all(np.hypot(*(xy - q)) >= rad + r for q, r in placed):
                placed.append((xy, rad))
                b.add(shape, [xy[0], xy[1], z + half[2]], half, rng.uniform(0, 2 * np.pi),
                      name=name)
                break
    return placed


def _table(b, rng, width, depth, height, centre_xy=(0.0, 0.0)):
    """Static table (top + 4 legs); returns the top surface height."""
    thick = rng.uniform(0.02, 0.05)
    leg = rng.uniform(0.03, 0.06)
    mat = b.material()
    cx, cy = centre_xy
    b.add(BOX, [cx, cy, height - thick / 2], [width / 2, depth / 2, thick / 2], mat=mat)
    leg_mat = b.material()
    for sx in (-1, 1):
        for sy in (-1, 1):
            b.add(BOX, [cx + sx * (width / 2 - leg), cy + sy * (depth / 2 - leg),
                        (height - thick) / 2],
                  [leg / 2, leg / 2, (height - thick) / 2], mat=leg_mat)
    return height


def _room_around(rng, half_x, half_y):
    lo = np.array([-half_x, -half_y, 0.0])
    hi = np.array([half_x, half_y, rng.uniform(2.4, 3.2)])
    return lo, hi


def _tabletop(rng):
    width = rng.uniform(0.6, 1.5)
    depth = width * rng.uniform(0.5, 0.9)
    b = _Builder(rng, width)
    top = _table(b, rng, width, depth, rng.uniform(0.6, 0.9))
    m = 0.02
    _scatter(b, rng, int(rng.integers(2, 13)), (-width / 2 + m, -depth / 2 + m),
             (width / 2 - m, depth / 2 - m), top, 0.02, 0.3)
    lo, hi = _room_around(rng, width / 2 + rng.uniform(0.8, 2.5), depth / 2 + rng.uniform(0.8, 2.5))
    focus = np.array([0.0, 0.0, top + 0.05])
    cam = dict(head=(0.5, 1.5), wrist=(0.2, 0.6), elev=(30, 75), baseline=(0.05, 0.12),
               ring=(0.4, 1.2), az=(-np.pi, np.pi))
    return b.build('tabletop', focus, width / 2, lo, hi, cam)


def _bin(rng):
    width = rng.uniform(0.6, 1.2)
    depth = width * rng.uniform(0.6, 0.9)
    b = _Builder(rng, width)
    top = _table(b, rng, width, depth, rng.uniform(0.5, 0.8))
    bx, by = rng.uniform(0.25, 0.6) * width, rng.uniform(0.3, 0.8) * depth
    bh = rng.uniform(0.08, 0.25)
    wall = rng.uniform(0.005, 0.015)
    bmat = b.material()
    b.add(BOX, [0, 0, top + wall / 2], [bx / 2, by / 2, wall / 2], mat=bmat)
    for s in (-1, 1):
        b.add(BOX, [s * (bx / 2 - wall / 2), 0, top + bh / 2], [wall / 2, by / 2, bh / 2],
              mat=bmat)
        b.add(BOX, [0, s * (by / 2 - wall / 2), top + bh / 2], [bx / 2 - wall, wall / 2, bh / 2],
              mat=bmat)
    inner = (bx / 2 - wall - 0.003, by / 2 - wall - 0.003)
    placed = _scatter(b, rng, int(rng.integers(3, 12)), (-inner[0], -inner[1]), inner,
                      top + wall, 0.02, min(0.15, bh * 1.2))
    # A second layer resting on top of the first makes a pile.
    _scatter(b, rng, int(rng.integers(0, 4)), (-inner[0], -inner[1]), inner,
             top + wall + bh * 0.4, 0.02, 0.08)
    del placed
    lo, hi = _room_around(rng, width / 2 + rng.uniform(0.8, 2.0), depth / 2 + rng.uniform(0.8, 2.0))
    focus = np.array([0.0, 0.0, top + bh / 2])
    cam = dict(head=(0.5, 1.3), wrist=(0.25, 0.6), elev=(45, 80), baseline=(0.05, 0.12),
               ring=(0.4, 1.0), az=(-np.pi, np.pi))
    return b.build('bin', focus, max(bx, by) / 2 + 0.1, lo, hi, cam)


def _shelf(rng):
    width = rng.uniform(0.6, 1.4)
    depth = rng.uniform(0.25, 0.45)
    height = rng.uniform(1.0, 2.0)
    n_boards = int(rng.integers(2, 5))
    b = _Builder(rng, width)
    t = rng.uniform(0.015, 0.03)
    mat = b.material()
    lo, hi = _room_around(rng, width / 2 + rng.uniform(1.0, 2.5), rng.uniform(1.5, 2.5))
    y_back = lo[1] + rng.uniform(0.0, 0.3)  # the shelf stands near the -y wall
    yc = y_back + depth / 2
    b.add(BOX, [0, y_back + t / 2, height / 2], [width / 2, t / 2, height / 2], mat=mat)
    for s in (-1, 1):
        b.add(BOX, [s * (width / 2 - t / 2), yc, height / 2], [t / 2, depth / 2, height / 2],
              mat=mat)
    levels = np.linspace(0.1, height - t, n_boards + 1)
    for z in levels:
        b.add(BOX, [0, yc, z], [width / 2 - t, depth / 2, t / 2], mat=mat)
    gap = levels[1] - levels[0]
    for z in levels[:-1]:
        _scatter(b, rng, int(rng.integers(1, 6)), (-width / 2 + t, y_back + t),
                 (width / 2 - t, y_back + depth), z + t / 2, 0.03, min(0.3, gap * 0.8))
    focus = np.array([0.0, yc, height * rng.uniform(0.35, 0.65)])
    cam = dict(head=(0.6, 1.5), wrist=(0.25, 0.6), elev=(-10, 35), baseline=(0.05, 0.12),
               ring=(0.6, 1.4), az=(np.pi / 2 - 0.9, np.pi / 2 + 0.9))
    return b.build('shelf', focus, max(width, height) / 2, lo, hi, cam)


def _room(rng):
    sx, sy = rng.uniform(2.0, 10.0), rng.uniform(2.0, 10.0)
    b = _Builder(rng, float(np.sqrt(sx * sy)))
    lo = np.array([-sx / 2, -sy / 2, 0.0])
    hi = np.array([sx / 2, sy / 2, rng.uniform(2.4, 3.5)])
    placed = []
    n = int(rng.integers(3, 11))
    for _ in range(n):
        shape = int(rng.choice(3, p=[0.6, 0.3, 0.1]))
        if shape == BOX:
            half = np.array([rng.uniform(0.2, 1.0), rng.uniform(0.2, 0.6),
                             rng.uniform(0.2, 1.0)])
            rad = float(np.hypot(half[0], half[1]))
        elif shape == CYLINDER:
            r = rng.uniform(0.1, 0.4)
            half = np.array([r, r, rng.uniform(0.2, 0.6)])
            rad = r
        else:
            r = rng.uniform(0.1, 0.35)
            half = np.array([r, r, r])
            rad = r
        if np.any(2 * (rad + 0.05) >= hi[:2] - lo[:2]):
            continue
        for _ in range(30):
            xy = rng.uniform(lo[:2] + rad + 0.05, hi[:2] - rad - 0.05)
            if all(np.hypot(*(xy - q)) >= rad + r for q, r in placed):
                placed.append((xy, rad))
                b.add(shape, [xy[0], xy[1], half[2]], half, rng.uniform(0, 2 * np.pi),
                      name=SHAPE_NAMES[shape])
                break
    # The cameras' focus: a free point (not inside furniture).
    for _ in range(50):
        focus = np.array([rng.uniform(-0.25, 0.25) * sx, rng.uniform(-0.25, 0.25) * sy,
                          rng.uniform(0.3, 1.0)])
        if not b.inside(focus, margin=0.05):
            break
    cam = dict(head=(1.5, 5.0), wrist=(0.5, 1.2), elev=(5, 35), baseline=(0.1, 0.3),
               ring=(1.2, 4.0), az=(-np.pi, np.pi))
    return b.build('room', focus, 0.25 * min(sx, sy) + 0.5, lo, hi, cam)


_BUILDERS = dict(tabletop=_tabletop, bin=_bin, shelf=_shelf, room=_room)


def sample_scene(rng, kind=None):
    """A random scene of `kind` (one of KINDS; None picks one with rng)."""
    if kind is None:
        kind = KINDS[int(rng.integers(len(KINDS)))]
    if kind not in _BUILDERS:
        raise ValueError(f'unknown scene kind {kind!r}; expected one of {KINDS}')
    return _BUILDERS[kind](rng)


def inside_any(scene, p, margin=0.0):
    """True if point p (3,) lies inside (or within `margin` of) any primitive."""
    local = np.einsum('pji,pj->pi', scene.rot, p[None] - scene.centre)
    h = scene.half + margin
    box = np.all(np.abs(local) <= h, axis=1)
    cyl = (np.hypot(local[:, 0], local[:, 1]) <= h[:, 0]) & (np.abs(local[:, 2]) <= h[:, 2])
    sph = np.linalg.norm(local, axis=1) <= h[:, 0]
    hit = np.where(scene.shape == BOX, box, np.where(scene.shape == CYLINDER, cyl, sph))
    return bool(hit.any())
