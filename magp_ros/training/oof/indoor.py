"""Indoor layouts: corridor, cluttered floor, kitchen counters. World z up, metres."""

import numpy as np

from .builder import Builder, loguniform, scatter
from .materials import hsv


def _object(b, x, y, z0, s, typ, mat):
    """One free-standing object of size ~s (m) on the surface z = z0; returns its top height and
    footprint radius, and registers it as a target."""
    rng = b.rng
    if typ == 'box':
        h = s * rng.uniform(0.5, 1.3, 3)
        b.box((x, y, z0 + h[2]), h, rng.uniform(0, np.pi), mat)
        top, fr = z0 + 2 * h[2], float(np.hypot(h[0], h[1]))
    elif typ == 'can':
        r, hz = s * rng.uniform(0.3, 0.6), s * rng.uniform(0.5, 1.6)
        b.cyl((x, y, z0 + hz), r, hz, mat)
        top, fr = z0 + 2 * hz, r
    elif typ == 'log':
        r, hz = s * rng.uniform(0.25, 0.5), s * rng.uniform(0.8, 2.0)
        b.lying_cyl((x, y, z0 + r), r, hz, rng.uniform(0, np.pi), mat)
        top, fr = z0 + 2 * r, hz
    elif typ == 'ball':
        r = s * rng.uniform(0.35, 0.8)
        b.sphere((x, y, z0 + r), r, mat)
        top, fr = z0 + 2 * r, r
    else:  # flat: book, mat, tray
        h = np.array([s * rng.uniform(0.7, 1.5), s * rng.uniform(0.5, 1.1), rng.uniform(0.005, 0.02)])
        b.box((x, y, z0 + h[2]), h, rng.uniform(0, np.pi), mat)
        top, fr = z0 + 2 * h[2], float(np.hypot(h[0], h[1]))
    b.target((x, y, (z0 + top) / 2), max(fr, top - z0) * 0.6 + 0.02)
    return top, fr


def corridor(rng):
    b = Builder(rng, 'corridor')
    L, W, Hh = rng.uniform(6, 14), rng.uniform(1.4, 3.0), rng.uniform(2.3, 3.2)
    floor = b.rmat(patterns=('tiles', 'checker', 'lowtex', 'wood', 'noise'), sat=(0.0, 0.4))
    walls = [b.rmat(patterns=('lowtex', 'plain', 'noise', 'stripes'), sat=(0.02, 0.4),
                    val=(0.55, 0.95)) for _ in range(2)]
    ceil = b.plain(hsv(0.1, 0.05, rng.uniform(0.7, 0.95)), 'lowtex')
    b.room((-L / 2, -W / 2, 0), (L / 2, W / 2, Hh), floor,
           [walls[0], walls[0], walls[1], walls[int(rng.integers(2))]], ceil)
    skirt = b.rmat(patterns=('plain', 'wood'), val=(0.1, 0.5))
    for side in (-1, 1):
        b.box((0, side * (W / 2 - 0.012), 0.05), (L / 2, 0.012, 0.05), mat=skirt)
    trim = b.rmat(patterns=('plain', 'lowtex'), val=(0.2, 0.9))
    for side in (-1, 1):
        yw, inward = side * W / 2, -side
        x = -L / 2 + rng.uniform(0.3, 1.2)
        while x < L / 2 - 1.2:
            f = rng.choice(['door', 'pillar', 'board', 'radiator', 'gap'], p=[.3, .2, .2, .15, .15])
            if f == 'door':
                w, h = rng.uniform(0.8, 1.0), rng.uniform(1.95, 2.15)
                panel = b.rmat(patterns=('wood', 'plain', 'stripes', 'lowtex'))
                b.box((x + w / 2, yw + inward * 0.02, h / 2), (w / 2, 0.02, h / 2), mat=panel)
                for xj in (x - 0.03, x + w + 0.03):
                    b.box((xj, yw + inward * 0.03, h / 2 + 0.03), (0.03, 0.03, h / 2 + 0.03), mat=trim)
                b.box((x + w / 2, yw + inward * 0.03, h + 0.03), (w / 2, 0.03, 0.03), mat=trim)
                b.lying_cyl((x + w - 0.12, yw + inward * 0.07, 1.0), 0.012, 0.06, 0.0, trim)
                b.target((x + w / 2, yw + inward * 0.04, 1.1), 0.5, (0, inward, 0))
                x += w + 0.06
            elif f == 'pillar':
                pw, dep = rng.uniform(0.25, 0.5), rng.uniform(0.1, 0.3)
                if rng.uniform() < 0.5:
                    b.box((x + pw / 2, yw + inward * dep / 2, Hh / 2), (pw / 2, dep / 2, Hh / 2), mat=trim)
                else:
                    b.cyl((x + pw / 2, yw, Hh / 2), pw / 2, Hh / 2, trim)
                b.target((x + pw / 2, yw + inward * dep, 1.2), 0.4, (0, inward, 0))
                x += pw
            elif f == 'board':
                w, h = rng.uniform(0.5, 1.4), rng.uniform(0.4, 0.9)
                z = rng.uniform(1.0, 1.6)
                poster = b.rmat(patterns=('checker', 'noise', 'stripes', 'brick'))
                b.box((x + w / 2, yw + inward * 0.012, z), (w / 2, 0.012, h / 2), mat=poster)
                b.target((x + w / 2, yw + inward * 0.02, z), max(w, h) / 2, (0, inward, 0))
                x += w
            elif f == 'radiator':
                w, h = rng.uniform(0.6, 1.2), rng.uniform(0.4, 0.6)
                rad = b.plain(hsv(0.1, 0.05, rng.uniform(0.6, 0.95)), 'stripes')
                b.mats[rad].scale, b.mats[rad].axis = rng.uniform(0.03, 0.06), 0
                b.box((x + w / 2, yw + inward * 0.06, 0.15 + h / 2), (w / 2, 0.04, h / 2), mat=rad)
                b.target((x + w / 2, yw + inward * 0.1, 0.15 + h / 2), max(w, h) / 2, (0, inward, 0))
                x += w
            x += rng.uniform(0.3, 1.5)
    if rng.uniform() < 0.4:  # handrail on supports
        side = rng.choice([-1, 1])
        y = side * (W / 2 - 0.07)
        b.lying_cyl((0, y, 0.9), 0.025, L / 2 - 0.5, 0.0, trim)
        for x in np.arange(-L / 2 + 0.8, L / 2 - 0.5, 1.5):
            b.lying_cyl((x, side * (W / 2 - 0.035), 0.9), 0.012, 0.035, np.pi / 2, trim)
    placed = []
    for i, x, y, r in scatter(rng, placed, int(rng.integers(1, 6)),
                              lambda: (rng.uniform(-L / 2 + 0.6, L / 2 - 0.6),
                                       rng.choice([-1, 1]) * (W / 2 - 0.35)),
                              lambda i: 0.3):
        typ = rng.choice(['box', 'can', 'ball'])
        _object(b, x, y, 0.0, rng.uniform(0.12, 0.3), typ, b.rmat())
    panel = b.plain(hsv(0.12, 0.03, 1.0))
    xs = np.arange(-L / 2 + rng.uniform(0.8, 1.5), L / 2 - 0.5, rng.uniform(1.8, 3.0))
    for x in xs:
        b.box((x, 0, Hh - 0.006), (0.3, min(0.3, W / 4), 0.006), mat=panel)
    for x in rng.choice(xs, size=min(len(xs), int(rng.integers(1, 3))), replace=False):
        b.point_light((x, rng.uniform(-0.2, 0.2) * W, Hh - 0.25), rng.uniform(1.5, 4.0))
    b.dir_light(rng.uniform(20, 60), rng.uniform(0.1, 0.35), shadow=False)
    return b.finish((-L / 2 + 0.4, -W / 2 + 0.35, 0.5), (L / 2 - 0.4, W / 2 - 0.35, Hh - 0.3),
                    (-15, 30), (0.8, 4.0), hsv(0.1, 0.1, rng.uniform(0.4, 0.6)))


def clutter(rng):
    b = Builder(rng, 'clutter')
    sx, sy, hz = rng.uniform(4, 8), rng.uniform(4, 8), rng.uniform(2.6, 3.2)
    floor = b.rmat(patterns=('wood', 'tiles', 'noise', 'checker', 'lowtex'), sat=(0.0, 0.5))
    wall = b.rmat(patterns=('lowtex', 'plain', 'noise'), sat=(0.0, 0.3), val=(0.5, 0.95))
    wall2 = b.rmat(patterns=('lowtex', 'stripes', 'brick'), sat=(0.0, 0.3), val=(0.5, 0.95))
    b.room((-sx / 2, -sy / 2, 0), (sx / 2, sy / 2, hz), floor, [wall, wall, wall2, wall],
           b.plain(hsv(0.1, 0.04, 0.9), 'lowtex'))
    rc = rng.uniform(0.7, min(1.8, min(sx, sy) / 2 - 1.0))
    c = rng.uniform(-1, 1, 2) * (np.array([sx, sy]) / 2 - rc - 0.8)
    if rng.uniform() < 0.5:
        rug = b.rmat(patterns=('stripes', 'checker', 'noise'))
        b.box((c[0], c[1], 0.004), (rng.uniform(0.6, 1.5), rng.uniform(0.4, 1.0), 0.004),
              rng.uniform(0, np.pi), rug)
    placed = []
    tops = []  # (x, y, top, r) of boxes, for stacking
    n = int(rng.integers(12, 36))

    def xy():
        r, a = rc * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
        return c[0] + r * np.cos(a), c[1] + r * np.sin(a)

    sizes = [loguniform(rng, 0.04, 0.3) for _ in range(n)]
    for i, x, y, r in scatter(rng, placed, n, xy, lambda i: sizes[i] * 0.9):
        typ = rng.choice(['box', 'can', 'log', 'ball', 'flat'], p=[.4, .2, .15, .15, .1])
        top, fr = _object(b, x, y, 0.0, sizes[i], typ, b.rmat())
        if typ == 'box':
            tops.append((x, y, top, fr))
    for x, y, top, fr in tops:  # stack a few smaller things on boxes
        if rng.uniform() < 0.35:
            typ = rng.choice(['box', 'can', 'ball'])
            _object(b, x + rng.normal(0, 0.2 * fr), y + rng.normal(0, 0.2 * fr), top,
                    fr * rng.uniform(0.3, 0.6), typ, b.rmat())
    b.point_light((c[0] + rng.normal(0, 0.8), c[1] + rng.normal(0, 0.8), hz - 0.2),
                  rng.uniform(3.0, 7.0))
    if rng.uniform() < 0.5:
        b.point_light((rng.uniform(-sx, sx) / 3, rng.uniform(-sy, sy) / 3, hz - 0.3),
                      rng.uniform(1.0, 3.0))
    b.dir_light(rng.uniform(30, 70), rng.uniform(0.1, 0.3), shadow=False)
    return b.finish((-sx / 2 + 0.3, -sy / 2 + 0.3, 0.35), (sx / 2 - 0.3, sy / 2 - 0.3, 2.2),
                    (25, 75), (0.6, 2.8), hsv(0.1, 0.08, rng.uniform(0.35, 0.55)))


def _counter(b, x0, x1, y_wall, ht, side, cab, top, along_x=True):
    """A base-cabinet run against a wall, from x0 to x1 along the wall, front facing `side`
    (+1/-1 along the wall normal). along_x False swaps world x and y. Returns the worktop
    rectangle (xmin, xmax, ymin, ymax) in world and its height."""
    def P(a, n, z):  # (along, normal offset, z) -> world point
        return (a, n, z) if along_x else (n, a, z)
    L, mid = x1 - x0, (x0 + x1) / 2
    yc = y_wall + side * 0.3
    hb = (L / 2, 0.29, (ht - 0.04) / 2) if along_x else (0.29, L / 2, (ht - 0.04) / 2)
    b.box(P(mid, yc, (ht - 0.04) / 2), hb, 0.0, cab)
    ht_ = (L / 2 + 0.02, 0.31, 0.02) if along_x else (0.31, L / 2 + 0.02, 0.02)
    b.box(P(mid, y_wall + side * 0.31, ht - 0.02), ht_, 0.0, top)
    handle = b.plain(hsv(0.0, 0.0, 0.7), gloss=0.5)
    for a in np.arange(x0 + 0.3, x1 - 0.1, 0.6):
        b.lying_cyl(P(a, y_wall + side * 0.61, ht - 0.15), 0.01, 0.06, 0.0 if along_x else np.pi / 2,
                    handle)
    lo = np.array(P(x0 + 0.05, y_wall + side * 0.05, 0))[:2]
    hi = np.array(P(x1 - 0.05, y_wall + side * 0.55, 0))[:2]
    return np.minimum(lo, hi), np.maximum(lo, hi), ht


def _items(b, lo, hi, z, n):
    rng = b.rng
    placed = []
    kinds = ['bottle', 'cup', 'fruit', 'carton', 'board', 'pot', 'bowl']
    for i, x, y, r in scatter(rng, placed, n, lambda: tuple(rng.uniform(lo, hi)),
                              lambda i: rng.uniform(0.05, 0.12)):
        k = rng.choice(kinds)
        m = b.rmat()
        if k == 'bottle':
            rb, hb = rng.uniform(0.03, 0.045), rng.uniform(0.1, 0.16)
            b.cyl((x, y, z + hb), rb, hb, m)
            b.cyl((x, y, z + 2 * hb + 0.04), rb * 0.35, 0.04, m)
            b.target((x, y, z + hb), hb + 0.04)
        elif k in ('cup', 'pot'):
            rr, hh = (0.04, 0.05) if k == 'cup' else (rng.uniform(0.08, 0.12), rng.uniform(0.06, 0.1))
            b.cyl((x, y, z + hh), rr, hh, m)
            b.target((x, y, z + hh), hh + rr)
        elif k == 'fruit':
            for j in range(int(rng.integers(1, 4))):
                rf = rng.uniform(0.03, 0.05)
                b.sphere((x + rng.normal(0, 0.04), y + rng.normal(0, 0.04), z + rf), rf,
                         b.plain(hsv(rng.uniform(0.0, 0.3), 0.8, 0.8), 'noise'))
            b.target((x, y, z + 0.04), 0.1)
        elif k == 'carton':
            h = (rng.uniform(0.08, 0.12), rng.uniform(0.03, 0.05), rng.uniform(0.1, 0.16))
            b.box((x, y, z + h[2]), h, rng.uniform(0, np.pi), m)
            b.target((x, y, z + h[2]), h[2] + 0.02)
        elif k == 'board':
            h = (rng.uniform(0.15, 0.22), rng.uniform(0.1, 0.15), 0.01)
            b.box((x, y, z + 0.01), h, rng.uniform(0, np.pi), b.rmat(patterns=('wood',)))
            b.target((x, y, z + 0.01), 0.2)
        else:  # bowl: a sphere sunk into the worktop
            rr = rng.uniform(0.07, 0.1)
            b.sphere((x, y, z + 0.3 * rr), rr, m)
            b.target((x, y, z + 0.5 * rr), rr)


def kitchen(rng):
    b = Builder(rng, 'kitchen')
    sx, sy, hz = rng.uniform(3.5, 6), rng.uniform(3.2, 5), rng.uniform(2.4, 2.8)
    floor = b.rmat(patterns=('tiles', 'checker', 'wood', 'lowtex'), sat=(0.0, 0.4))
    wall = b.rmat(patterns=('lowtex', 'plain'), sat=(0.0, 0.3), val=(0.6, 0.95))
    b.room((-sx / 2, -sy / 2, 0), (sx / 2, sy / 2, hz), floor, [wall] * 4,
           b.plain(hsv(0.1, 0.03, 0.9), 'lowtex'))
    cab = b.rmat(patterns=('plain', 'lowtex', 'wood', 'stripes'))
    top = b.rmat(patterns=('noise', 'wood', 'lowtex', 'checker'), val=(0.2, 0.9))
    b.mats[top].gloss = rng.choice([0.0, 0.3, 0.6])
    ht = rng.uniform(0.86, 0.94)
    Lc = rng.uniform(1.8, min(4.0, sx - 0.6))
    x0 = rng.uniform(-sx / 2 + 0.05, sx / 2 - 0.05 - Lc)
    tops = [_counter(b, x0, x0 + Lc, sy / 2, ht, -1, cab, top)]
    splash = b.rmat(patterns=('tiles', 'lowtex', 'brick'), val=(0.5, 0.95))
    b.rect((x0 + Lc / 2, sy / 2 - 0.003, ht + 0.3), (0, -1, 0), (1, 0, 0), Lc / 2, 0.3, splash)
    if rng.uniform() < 0.8:
        zc = rng.uniform(1.45, 1.55) + 0.35
        b.box((x0 + Lc / 2, sy / 2 - 0.175, zc), (Lc / 2, 0.175, 0.35), 0.0, cab)
        b.point_light((x0 + Lc / 2, sy / 2 - 0.3, zc - 0.42), rng.uniform(0.2, 0.6))
    if rng.uniform() < 0.4:  # L-run along the -x wall
        L2 = rng.uniform(1.2, sy - 1.2)
        tops.append(_counter(b, sy / 2 - 0.6 - L2, sy / 2 - 0.6, -sx / 2, ht, 1, cab, top, False))
    if rng.uniform() < 0.5 and sy > 3.6:  # island
        hx, hy = rng.uniform(0.5, 1.0), rng.uniform(0.35, 0.5)
        cx, cy = rng.uniform(-0.5, 0.5), sy / 2 - 0.6 - 1.0 - hy
        b.box((cx, cy, (ht - 0.04) / 2), (hx, hy, (ht - 0.04) / 2), 0.0, cab)
        b.box((cx, cy, ht - 0.02), (hx + 0.03, hy + 0.03, 0.02), 0.0, top)
        tops.append((np.array([cx - hx + 0.05, cy - hy + 0.05]),
                     np.array([cx + hx - 0.05, cy + hy - 0.05]), ht))
    dark = b.plain(hsv(0.0, 0.0, 0.12), gloss=0.4)
    lo, hi, z = tops[0]
    if rng.uniform() < 0.7:  # hob with burners
        x = rng.uniform(lo[0] + 0.3, hi[0] - 0.3)
        b.box((x, sy / 2 - 0.3, z + 0.004), (0.3, 0.26, 0.004), 0.0, dark)
        burner = b.plain(hsv(0.0, 0.0, 0.3))
        for dx in (-0.15, 0.15):
            for dy in (-0.12, 0.12):
                b.cyl((x + dx, sy / 2 - 0.3 + dy, z + 0.012), 0.07, 0.004, burner)
    for lo, hi, z in tops:
        _items(b, lo, hi, z, int(rng.integers(3, 9)))
    b.point_light((rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), hz - 0.2), rng.uniform(3, 7))
    b.dir_light(rng.uniform(20, 50), rng.uniform(0.1, 0.4), shadow=False)
    return b.finish((-sx / 2 + 0.3, -sy / 2 + 0.3, 0.8), (sx / 2 - 0.3, sy / 2 - 0.3, 2.0),
                    (10, 60), (0.5, 2.8), hsv(0.1, 0.08, rng.uniform(0.35, 0.55)))
