"""Outdoor-ish layout: a street canyon of building facades with windows, sidewalks, street
furniture, parked cars and trees, under a sun (shadowed) and a sky (depth inf)."""

import numpy as np

from .builder import Builder
from .materials import hsv, make


def _building(b, x0, w, h, side, y_face):
    """A building block of width w and height h whose facade is the plane y = y_face, facing
    the street at -side."""
    rng = b.rng
    wall = b.rmat(patterns=('brick', 'lowtex', 'stripes', 'noise', 'plain'), sat=(0.05, 0.45),
                  val=(0.35, 0.9))
    b.box((x0 + w / 2, y_face + side * 4.0, h / 2), (w / 2, 4.0, h / 2), 0.0, wall)
    glass = b.plain(hsv(rng.uniform(0.5, 0.65), 0.3, rng.uniform(0.1, 0.3)), gloss=0.6)
    frame = b.rmat(patterns=('plain',), sat=(0.0, 0.2), val=(0.2, 0.95))
    fh = rng.uniform(2.8, 3.4)
    ww, wh = rng.uniform(0.8, 1.5), rng.uniform(1.1, 1.7)
    gap = rng.uniform(0.6, 1.6)
    nwin = int((w - 0.6) // (ww + gap))
    out = -side  # towards the street
    if nwin > 0:
        xs = x0 + w / 2 + (np.arange(nwin) - (nwin - 1) / 2) * (ww + gap)
        for f in range(1, min(int(h // fh), 4)):
            zc = f * fh + 0.9 + wh / 2
            if zc + wh / 2 > h - 0.3:
                break
            for x in xs:
                b.box((x, y_face + out * 0.03, zc), (ww / 2, 0.03, wh / 2), 0.0, glass)
                b.box((x, y_face + out * 0.07, zc - wh / 2 - 0.03), (ww / 2 + 0.05, 0.07, 0.03),
                      0.0, frame)
                if f == 1:
                    b.target((x, y_face + out * 0.05, zc), max(ww, wh) / 2 + 0.2, (0, out, 0))
    # ground floor: door and a shop window, sometimes an awning
    xd = x0 + rng.uniform(0.5, max(0.6, w - 1.5))
    door = b.rmat(patterns=('wood', 'plain', 'stripes'))
    b.box((xd + 0.5, y_face + out * 0.04, 1.1), (0.5, 0.04, 1.1), 0.0, door)
    b.target((xd + 0.5, y_face + out * 0.05, 1.1), 0.8, (0, out, 0))
    if w > 5 and rng.uniform() < 0.6:
        sw = min(2.5, w - 3.0)
        xs_ = x0 + w - 0.3 - sw / 2 if xd < x0 + w / 2 else x0 + 0.3 + sw / 2
        b.box((xs_, y_face + out * 0.03, 1.4), (sw / 2, 0.03, 0.9), 0.0, glass)
        if rng.uniform() < 0.5:
            awning = b.rmat(patterns=('stripes',))
            b.box((xs_, y_face + out * 0.6, 2.6), (sw / 2 + 0.2, 0.6, 0.02), 0.0, awning)
        b.target((xs_, y_face + out * 0.05, 1.4), sw / 2, (0, out, 0))


def _car(b, x, y, yaw):
    rng = b.rng
    paint = b.plain(hsv(rng.uniform(), rng.uniform(0.0, 0.8), rng.uniform(0.2, 0.9)),
                    gloss=0.5)
    c, s = np.cos(yaw), np.sin(yaw)
    b.box((x, y, 0.6), (2.1, 0.88, 0.35), yaw, paint)
    off = rng.uniform(-0.4, 0.1)
    b.box((x + off * c, y + off * s, 1.2), (1.1, 0.8, 0.27), yaw,
          b.plain(hsv(0.6, 0.2, 0.15), gloss=0.6))
    tyre = b.plain(hsv(0.0, 0.0, 0.06))
    for a in (-1.35, 1.35):
        for o in (-0.8, 0.8):
            b.lying_cyl((x + a * c - o * s, y + a * s + o * c, 0.32), 0.32, 0.11,
                        yaw + np.pi / 2, tyre)
    b.target((x, y, 0.8), 1.2)


def facade(rng):
    b = Builder(rng, 'facade')
    sw, walk, Lx = rng.uniform(6, 11), rng.uniform(1.5, 3.0), rng.uniform(10, 16)
    Y = sw / 2 + walk
    asphalt = b.mat(make(rng, 'noise', hsv(0.6, 0.05, rng.uniform(0.2, 0.35)), scale=0.05))
    b.rect((0, 0, 0), (0, 0, 1), (1, 0, 0), Lx + 12, Y + 12, asphalt)
    pave = b.rmat(patterns=('tiles', 'noise', 'lowtex', 'checker'), sat=(0.0, 0.2), val=(0.4, 0.8))
    curb = rng.uniform(0.1, 0.17)
    for side in (-1, 1):
        b.box((0, side * (sw / 2 + walk / 2), curb / 2), (Lx + 12, walk / 2, curb / 2), 0.0, pave)
    for side in (1, -1):
        if side == -1 and rng.uniform() < 0.25:
            hedge = b.mat(make(rng, 'noise', hsv(0.3, 0.5, 0.35), scale=0.08))
            b.box((0, -Y - 0.4, 0.6), (Lx + 12, 0.4, 0.6), 0.0, hedge)
            continue
        x = -Lx - 4
        while x < Lx + 4:
            w = rng.uniform(4, 10)
            _building(b, x, w, rng.uniform(5, 14), side, side * Y)
            x += w
    for xe in (-1, 1):  # close the canyon's ends (mostly)
        if rng.uniform() < 0.8:
            wall = b.rmat(patterns=('brick', 'lowtex', 'noise'), val=(0.3, 0.8))
            b.box((xe * (Lx + 8), 0, 6), (4, Y + 8, 6), 0.0, wall)
    metal = b.plain(hsv(0.0, 0.0, rng.uniform(0.15, 0.5)), gloss=0.3)
    for side in (-1, 1):
        yk = side * (sw / 2 + 0.4)
        for x in np.arange(-Lx + rng.uniform(0, 4), Lx, rng.uniform(6, 12)):
            r = rng.uniform()
            if r < 0.4:  # lamp post
                hh = rng.uniform(3.5, 5.0)
                b.cyl((x, yk, hh / 2), 0.06, hh / 2, metal)
                b.sphere((x, yk, hh + 0.15), 0.18, b.plain(hsv(0.12, 0.1, 0.9)))
                b.target((x, yk, 1.5), 0.5)
            elif r < 0.75:  # tree
                th = rng.uniform(2.0, 3.0)
                b.cyl((x, yk, th / 2), rng.uniform(0.1, 0.2), th / 2,
                      b.mat(make(rng, 'noise', hsv(0.08, 0.5, 0.3), scale=0.03)))
                rr = rng.uniform(0.9, 1.5)
                b.sphere((x, yk, th + 0.7 * rr), rr,
                         b.mat(make(rng, 'noise', hsv(rng.uniform(0.2, 0.35), 0.6, 0.4), scale=0.06)))
                b.target((x, yk, 1.2), 0.5)
            else:  # bollards
                for j in range(int(rng.integers(3, 6))):
                    b.cyl((x + 1.4 * j, yk, 0.45), 0.08, 0.45, metal)
                b.target((x + 1.4, yk, 0.5), 1.5)
    for side in (-1, 1):
        x = -Lx + rng.uniform(0, 3)
        while x < Lx - 2:
            if rng.uniform() < 0.5:
                _car(b, x + 2.2, side * (sw / 2 - 1.2), rng.normal(0, 0.03) + (np.pi if side < 0 else 0))
            x += rng.uniform(5.0, 9.0)
    if rng.uniform() < 0.4:  # a bench on the sidewalk
        x = rng.uniform(-Lx / 2, Lx / 2)
        wood = b.rmat(patterns=('wood',))
        b.box((x, Y - 0.6, 0.45), (0.9, 0.22, 0.03), 0.0, wood)
        b.box((x, Y - 0.4, 0.75), (0.9, 0.02, 0.2), 0.0, wood)
        for dx in (-0.8, 0.8):
            b.box((x + dx, Y - 0.6, 0.21), (0.03, 0.2, 0.21), 0.0, metal)
        b.target((x, Y - 0.5, 0.5), 0.9)
    overcast = rng.uniform() < 0.3
    sun = rng.uniform(0.5, 1.2) if overcast else rng.uniform(2.0, 4.0)
    b.dir_light(rng.uniform(20, 70), sun, shadow=True)
    horizon = hsv(0.58, 0.05 if overcast else 0.2, 0.9)
    zenith = hsv(0.6, 0.08 if overcast else 0.55, 0.85 if overcast else 0.75)
    amb = hsv(0.58, 0.2, rng.uniform(0.45, 0.65)) * (1.6 if overcast else 1.0)
    return b.finish((-Lx + 1, -Y + 0.5, 1.0), (Lx - 1, Y - 0.5, 3.0), (-20, 25), (2.0, 8.0), amb,
                    sky=(horizon, zenith))
