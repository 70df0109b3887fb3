"""Metric probe: do MAGP geometry tokens carry, in metres, what a manipulation policy needs?

    python -m magp_ros.training.probe            # or: magp_eval --probe
    python -m magp_ros.training.probe --train 3000 --threads 2 --save-head magp_ros/weights/probe.safetensors   # the shipped head
    python -m magp_ros.training.probe --width 384 --height 288 --resolution 384   # 24x18 patch tokens

On held-out synthetic scenes (seeds >= 2e9; MAGP trains on small seeds) with 2 cameras, a
small head that reads only tokens (ProbeHead: learnable query tokens through MetricGrounding,
pointers into the tokens, an MLP) learns to answer, for two objects each named by a pixel in
view 0 (a "click": what a 2D detector, a VLM's pointing or a user gives a policy): the first
object's 3D centre, its size (three edge lengths, sorted) and the distance between the two
centres, all in metres. The same head, with the same budget, is trained on each of:

  (a) metric: tokens computed with intrinsics, extrinsics and sensor depth given; centre in
      the world frame.
  (b) image only: tokens computed from the images alone (no intrinsics, pose or depth); the
      Reconstructor's world is then camera 0, so the centre is asked in camera 0's frame.
  (c) relative: the tokens of (a) with the metric anchor channels divided by the scene's
      median patch depth, a stand-in for geometry known only up to scale.

Test questions are fixed per scene (objects drawn by the seed, clicked at their most interior
pixel). Training draws a random object pair and random interior clicks per step, and a random
rigid change of world frame (rotation about z, shift), so the head has to read positions from
the tokens rather than memorise where tables are. Tokens and masks are cached under
out/probe/ keyed by the weights' hash, so reruns only retrain the heads.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

from magp_ros.policy import METRIC_CHANNELS
from magp_ros.probe_head import ProbeHead, save_head
from magp_ros.training import seeds

TRAIN_SEED0 = seeds.PROBE_TRAIN.start
TEST_SEED0 = seeds.PROBE_TEST.start
KINDS = ('tabletop', 'bin', 'shelf', 'room')
SMALL_KINDS = ('tabletop', 'bin', 'shelf')
SETTINGS = {
    'a': 'metric (camera + depth given)',
    'b': 'image only (metric inputs withheld)',
    'c': 'relative (tokens of (a), scale-normalised)',
}


# --------------------------------------------------------------------------- data

def _weights_tag(rec, weights):
    from magp_ros.weights import DEFAULT_WEIGHTS

    if weights == 'random':
        return 'random'   # untrained, seeded: for development only
    path = weights or DEFAULT_WEIGHTS
    h = hashlib.sha256()
    with open(path, 'rb') as f:
        for chunk in iter(lambda: f.read(1 << 20), b''):
            h.update(chunk)
    return h.hexdigest()[:12]


def render_scene(seed, kind, width, height):
    """Synthetic 2-view scene and the record the probe keeps of it (no tokens yet)."""
    from magp_ros.training.synth import sample_views

    s = sample_views(seed, 2, width, height, kind)
    objs = s['objects']
    return s, dict(seed=int(seed), kind=s['kind'], object_id0=s['object_id'][0].astype(np.int16),
                   obj_centre=np.array([o['centre'] for o in objs], float).reshape(-1, 3),
                   obj_dims=np.array([o['dims'] for o in objs], float).reshape(-1, 3),
                   cam_to_world=s['cam_to_world'], K=s['K'])


def clickable(rec, min_frac):
    """Objects covering >= min_frac of view 0."""
    ids = rec['object_id0']
    counts = np.bincount(ids[ids >= 0].ravel(), minlength=len(rec['obj_centre']))
    return np.flatnonzero(counts >= min_frac * ids.size)


def click_pool(rec, min_frac, grid=None):
    """Per clickable object of a scene: centre, sorted dims, the most interior pixel of its
    mask in view 0 and the pixels of its interior half (distance to the mask's edge >= half
    the largest), as normalised (u, v). Training draws clicks and object pairs from these.
    With grid (rows, cols): 'member', the fraction of each of view 0's patches the object
    covers (n_objects, rows*cols), what the head's membership learns."""
    import cv2

    ids = rec['object_id0']
    h, w = ids.shape
    objs = clickable(rec, min_frac)
    best, near, member = [], [], []
    for o in objs:
        if grid is not None:
            member.append(cv2.resize((ids == o).astype(np.float32), grid[::-1], interpolation=cv2.INTER_AREA).ravel())
        dist = cv2.distanceTransform(np.pad(ids == o, 1).astype(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1]
        v, u = np.unravel_index(int(np.argmax(dist)), dist.shape)
        best.append([(u + 0.5) / w, (v + 0.5) / h])
        vs, us = np.nonzero(dist >= 0.5 * dist.max())
        near.append(np.stack([(us + 0.5) / w, (vs + 0.5) / h], -1).astype(np.float32))
    pool = dict(objects=objs, centre=rec['obj_centre'][objs], size=np.sort(rec['obj_dims'][objs], 1)[:, ::-1].copy(),
                best=np.array(best, np.float32).reshape(-1, 2), near=near)
    if grid is not None:
        pool['member'] = np.array(member, np.float32).reshape(len(objs), -1)
    return pool


def pick_targets(rec, min_frac, grid=None):
    """The test question of a scene (None when fewer than two objects are clickable): two
    objects drawn by the scene's seed, each clicked at its most interior pixel in view 0 (what
    a 2D detector's box centre or a user's click gives), as normalised (u, v)."""
    pool = click_pool(rec, min_frac, grid)
    if len(pool['objects']) < 2:
        return None
    rng = np.random.default_rng([int(rec['seed']), 7])
    i, j = rng.choice(len(pool['objects']), 2, replace=False)
    c1, c2 = pool['centre'][i], pool['centre'][j]
    T0 = rec['cam_to_world'][0]
    out = dict(clicks=pool['best'][[i, j]], centre=c1, centre2=c2, size=pool['size'][i],
               distance=float(np.linalg.norm(c1 - c2)), cam0=T0,
               cam_distance=float(np.linalg.norm(c1 - T0[:3, 3])), pool=pool)
    if 'member' in pool:
        out['member'] = pool['member'][[i, j]]
    return out


def compute_tokens(rec, s, seed):
    from magp_ros.training.synth import simulate_depth_sensor

    rng = np.random.default_rng([seed, 11])
    depth = [simulate_depth_sensor(s['depth'][v], s['rgb'][v], rng, 'realistic', normal=s['normal'][v], K=s['K'][v])
             for v in range(len(s['rgb']))]
    a = rec(list(s['rgb']), K=list(s['K']), cam_to_world=list(s['cam_to_world']), depth=depth)['tokens']
    b = rec(list(s['rgb']))['tokens']
    return a.astype(np.float32), b.astype(np.float32)


def _save_npz(path, item):
    """Written whole or not at all: an interrupted run never leaves a truncated cache entry."""
    tmp = f'{path}.{os.getpid()}.tmp.npz'
    np.savez(tmp, **item)
    os.replace(tmp, path)


def build_split(rec, seed0, n, cache_dir, width, height, min_frac, grid=None, log=print):
    """n usable scenes (kinds in turn) from seeds seed0, seed0+1, ...; cached per seed."""
    os.makedirs(cache_dir, exist_ok=True)
    items, seed, t0, computed = [], seed0, time.perf_counter(), 0
    while len(items) < n:
        kind = KINDS[len(items) % len(KINDS)]
        path = os.path.join(cache_dir, f'{seed}_{kind}.npz')
        item = None
        if os.path.isfile(path):
            z = np.load(path, allow_pickle=False)
            item = {k: z[k] for k in z.files}
            if 'tok_a' not in item and len(clickable(item, min_frac)) >= 2:
                item = None          # cached as unusable under another --min-frac
        if item is None:
            s, item = render_scene(seed, kind, width, height)
            if len(clickable(item, min_frac)) >= 2:
                item['tok_a'], item['tok_b'] = compute_tokens(rec, s, seed)
                computed += 1
                if computed % 25 == 0:
                    log(f'  tokens for {len(items) + 1}/{n} scenes ({time.perf_counter() - t0:.0f} s)')
            _save_npz(path, item)
        tg = pick_targets(item, min_frac, grid) if 'tok_a' in item else None
        if tg is not None:
            items.append({k: v if k == 'pool' else np.asarray(v) for k, v in {**item, **tg}.items()
                          if k not in ('object_id0', 'obj_centre', 'obj_dims')})
        seed += 1
    return items


def stack(items):
    out = {}
    for k in items[0]:
        vals = [it[k] for it in items]
        out[k] = vals if k == 'pool' else np.stack(vals) if np.asarray(vals[0]).ndim else np.array(vals)
    return out


def setting_data(d, setting):
    """Tokens (metric anchors), per-scene anchor divisor, the frame the setting's targets are
    in (world, or camera 0 for image-only tokens) and the test targets in that frame."""
    n = len(d['seed'])
    tok = d['tok_b'] if setting == 'b' else d['tok_a']
    # image only: the tokens' world is camera 0
    frame = np.linalg.inv(d['cam0']) if setting == 'b' else np.tile(np.eye(4), (n, 1, 1))
    norm = np.ones(n, np.float32)
    if setting == 'c':
        norm = np.median(tok[:, :, 1:, -1].reshape(n, -1), axis=1).astype(np.float32)
    f32 = lambda a: torch.from_numpy(np.ascontiguousarray(a, np.float32))  # noqa: E731
    frame_t = f32(frame)
    return dict(tokens=f32(tok), norm=f32(norm), frame=frame_t, cam0=f32(d['cam0'][:, :3, 3]), pool=d['pool'],
                clicks=f32(d['clicks']), centre=_apply(frame_t, f32(d['centre'])),
                centre2=_apply(frame_t, f32(d['centre2'])), size=f32(d['size']), distance=f32(d['distance']),
                cam_distance=f32(d['cam_distance']), **({'member': f32(d['member'])} if 'member' in d else {}))


def _apply(T, x):
    return torch.einsum('bij,bj->bi', T[:, :3, :3], x) + T[:, :3, 3]


def sample_questions(batch, idx, gen):
    """Training questions: a random pair of clickable objects per scene, each clicked at a
    random pixel of its interior half (more questions than scenes; tokens stay the same)."""
    clicks, c1, c2, size, member = [], [], [], [], []
    for k in idx.tolist():
        pool = batch['pool'][k]
        n = len(pool['objects'])
        i = int(torch.randint(n, (1,), generator=gen))
        j = (i + 1 + int(torch.randint(n - 1, (1,), generator=gen))) % n
        pick = [pool['near'][o][int(torch.randint(len(pool['near'][o]), (1,), generator=gen))] for o in (i, j)]
        clicks.append(np.stack(pick))
        c1.append(pool['centre'][i])
        c2.append(pool['centre'][j])
        size.append(pool['size'][i])
        if 'member' in pool:
            member.append(pool['member'][[i, j]])
    f32 = lambda a: torch.from_numpy(np.asarray(a, np.float32))  # noqa: E731
    c1w, c2w = f32(c1), f32(c2)
    tgt = dict(centre=_apply(batch['frame'][idx], c1w), centre2=_apply(batch['frame'][idx], c2w),
               size=f32(size), distance=(c1w - c2w).norm(dim=1))
    if len(member) == len(c1):
        tgt['member'] = f32(member)                                                   # (B,2,rows*cols)
    return f32(clicks), tgt, (c1w - batch['cam0'][idx]).norm(dim=1)


def prepare(batch, idx, gen=None):
    """Batch of scenes idx -> (tokens, clicks, targets, camera distance). With gen (training):
    random questions (sample_questions) and a random rigid change of frame (yaw about z,
    shift of up to half the median patch depth) applied to anchors and centres. Anchors are
    then divided by the setting's per-scene divisor."""
    tok = batch['tokens'][idx].clone()
    m = METRIC_CHANNELS
    if gen is None:
        clicks, cam_d = batch['clicks'][idx], batch['cam_distance'][idx]
        tgt = {k: batch[k][idx] for k in ('centre', 'centre2', 'size', 'distance')}
    else:
        clicks, tgt, cam_d = sample_questions(batch, idx, gen)
        b = len(idx)
        a = (torch.rand(b, generator=gen) * 2 - 1) * math.pi
        R = torch.zeros(b, 3, 3)
        R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = a.cos(), -a.sin(), a.sin(), a.cos()
        R[:, 2, 2] = 1
        scale = tok[:, :, 1:, -1].flatten(1).median(1).values
        t = (torch.rand(b, 3, generator=gen) * 2 - 1) * 0.5 * scale[:, None]
        tok[..., -m:-1] = torch.einsum('bij,bvtj->bvti', R, tok[..., -m:-1]) + t[:, None, None]
        tgt['centre'] = torch.einsum('bij,bj->bi', R, tgt['centre']) + t
        tgt['centre2'] = torch.einsum('bij,bj->bi', R, tgt['centre2']) + t
    tok[..., -m:] /= batch['norm'][idx][:, None, None, None]
    return tok, clicks, tgt, cam_d


def loss_fn(pred, tgt, cam_distance):
    # errors relative to the camera distance, so tabletops and rooms weigh alike
    w = 1.0 / cam_distance.clamp(min=0.1)
    per = ((pred['centre'] - tgt['centre']).norm(dim=1) + (pred['centre2'] - tgt['centre2']).norm(dim=1)
           + (pred['size'] - tgt['size']).abs().sum(1) + (pred['distance'] - tgt['distance']).abs())
    loss = (per * w).mean()
    if 'member' in tgt:
        # which of view 0's patches belong to each clicked object (soft: covered fraction)
        n0 = tgt['member'].shape[-1]
        loss = loss + F.binary_cross_entropy_with_logits(pred['member_logits'][..., :n0], tgt['member'])
    return loss


def train_head(data, grid, token_dim, steps, batch_size, lr, seed, log=print):
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    head = ProbeHead(token_dim)
    opt = torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=0.01)
    warm = max(1, steps // 20)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / warm) * 0.5 * (1 + math.cos(math.pi * min(1.0, s / steps))))
    n = len(data['norm'])
    head.train()
    for step in range(steps):
        idx = torch.randint(n, (batch_size,), generator=gen)
        tok, clicks, tgt, cam_d = prepare(data, idx, gen)
        loss = loss_fn(head(tok, clicks, grid), tgt, cam_d)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(head.parameters(), 1.0)
        opt.step()
        sched.step()
        if (step + 1) % max(1, steps // 4) == 0:
            log(f'    step {step + 1}/{steps} loss {loss.item():.4f}')
    return head.eval()


@torch.no_grad()
def evaluate(head, data, grid, kinds):
    idx = torch.arange(len(data['norm']))
    tok, clicks, tgt, _ = prepare(data, idx)
    pred = head(tok, clicks, grid)
    pos = (pred['centre'] - tgt['centre']).norm(dim=1).numpy()
    size = (pred['size'] - tgt['size']).abs().mean(1).numpy()
    dist = (pred['distance'] - tgt['distance']).abs().numpy()
    rel = pos / data['cam_distance'].numpy()
    out = per_bucket(kinds, pos=pos, size=size, distance=dist, rel=rel)
    if 'member' in data:
        # how well the membership finds the clicked objects' patches in view 0 (IoU at 0.5)
        n0 = data['member'].shape[-1]
        found, true = pred['member_logits'][..., :n0] > 0, data['member'] > 0.5
        iou = ((found & true).sum(-1) / (found | true).sum(-1).clamp(min=1)).mean(1).numpy()
        for bucket, m in _buckets(kinds).items():
            if bucket in out:
                out[bucket]['member_iou'] = float(iou[m].mean())
    return out


def _buckets(kinds):
    kinds = np.asarray(kinds)
    return {'tabletop/bin/shelf': np.isin(kinds, SMALL_KINDS), 'room': kinds == 'room',
            'all': np.ones(len(kinds), bool)}


def per_bucket(kinds, **err):
    """Means (and the position median) per bucket, in cm / %; None where a row has no figure."""
    def fig(x):
        return float(x * 100) if np.isfinite(x) else None

    out = {}
    for name, m in _buckets(kinds).items():
        if not m.any():
            continue
        out[name] = dict(n=int(m.sum()),
                         position_cm=fig(err['pos'][m].mean()),
                         position_median_cm=fig(np.median(err['pos'][m])),
                         size_cm=fig(err['size'][m].mean()),
                         distance_cm=fig(err['distance'][m].mean()),
                         position_pct_of_cam_distance=fig(err['rel'][m].mean()))
    return out


def mask_extent_reference(test, kinds):
    """Reference row for size only: what one view's patch anchors show of an object found
    perfectly. The object's true mask in view 0 picks the patches (covered fraction >= 0.5);
    their (a) anchors' extents along their principal axes (max - min, sorted) are the size,
    with no learning: coarse patches blur small objects, and a room object's hidden depth is
    not seen (a learned head can correct that from priors)."""
    m = METRIC_CHANNELS
    err = np.full(len(kinds), np.nan)
    for k in range(len(kinds)):
        sel = test['member'][k, 0] >= 0.5
        p = test['tok_a'][k, 0, 1:, -m:-1][sel].astype(np.float64)
        e = np.zeros(3)
        if len(p) >= 2:
            c = p - p.mean(0)
            q = c @ np.linalg.svd(c, full_matrices=False)[2].T
            e[:q.shape[1]] = np.sort(q.max(0) - q.min(0))[::-1]
        err[k] = np.abs(e - test['size'][k]).mean()
    nan = np.full(len(kinds), np.nan)
    return per_bucket(kinds, pos=nan, size=err, distance=nan, rel=nan)


def prior_baseline(train, test, kinds):
    """Reference row: predict the training mean per bucket in camera 0's frame (knows nothing
    about the scene beyond its kind)."""
    def cam_frame(d):
        inv = np.linalg.inv(d['cam0'])
        return np.einsum('nij,nj->ni', inv[:, :3, :3], d['centre']) + inv[:, :3, 3]

    trk, tek = np.isin(train['kind'], SMALL_KINDS), np.isin(test['kind'], SMALL_KINDS)
    ctr, cte = cam_frame(train), cam_frame(test)
    pos, size, dist = np.zeros(len(tek)), np.zeros(len(tek)), np.zeros(len(tek))
    for flag in (True, False):
        mtr, mte = trk == flag, tek == flag
        if not mte.any():
            continue
        pos[mte] = np.linalg.norm(cte[mte] - ctr[mtr].mean(0), axis=1)
        size[mte] = np.abs(test['size'][mte] - train['size'][mtr].mean(0)).mean(1)
        dist[mte] = np.abs(test['distance'][mte] - train['distance'][mtr].mean())
    return per_bucket(kinds, pos=pos, size=size, distance=dist, rel=pos / test['cam_distance'])


# --------------------------------------------------------------------------- report

def markdown(results, meta):
    lines = ['| setting | scenes | position error (cm) | size error (cm) | distance error (cm) | position / camera distance |',
             '|---|---|---|---|---|---|']
    names = dict(SETTINGS, prior='reference: training mean per bucket (no tokens)')
    names['mask'] = "reference: view 0's true object mask over the (a) anchors, their extents (size only)"
    cell = lambda x, fmt: '—' if x is None else fmt.format(x)  # noqa: E731
    for key in ('a', 'b', 'c', 'prior', 'mask'):
        if key not in results:
            continue
        for bucket, r in results[key].items():
            if bucket == 'all':
                continue
            lines.append(f'| ({key}) {names[key]} | {bucket} ({r["n"]}) | {cell(r["position_cm"], "{:.1f}")} | '
                         f'{r["size_cm"]:.1f} | {cell(r["distance_cm"], "{:.1f}")} | '
                         f'{cell(r["position_pct_of_cam_distance"], "{:.1f}%")} |')
    return '\n'.join(lines)


def verdict(results):
    a, b, c = (results[k]['all'] for k in 'abc')
    checks = {
        'position: (b) / (a) >= 2': b['position_cm'] / a['position_cm'],
        'position: (c) / (a) >= 2': c['position_cm'] / a['position_cm'],
        'size: (b) / (a) >= 2': b['size_cm'] / a['size_cm'],
        'size: (c) / (a) >= 2': c['size_cm'] / a['size_cm'],
    }
    out = {k: dict(value=float(v), met=bool(v >= 2.0)) for k, v in checks.items()}
    out['(a) position < 10% of camera distance'] = dict(
        value=float(a['position_pct_of_cam_distance']), met=bool(a['position_pct_of_cam_distance'] < 10.0))
    for bucket in ('tabletop/bin/shelf', 'room'):
        if bucket in results['a']:
            v = results['a'][bucket]['position_pct_of_cam_distance']
            out[f'(a) position < 10% of camera distance, {bucket}'] = dict(value=float(v), met=bool(v < 10.0))
    return out


def run(args, log=print):
    torch.set_num_threads(int(args.threads))
    from magp_ros.engine.reconstructor import Reconstructor

    t0 = time.perf_counter()
    torch.manual_seed(0)  # only matters for weights='random'
    rec = Reconstructor(weights=args.weights, num_threads=args.threads, resolution=args.resolution or None)
    w_in, h_in = rec.input_size
    grid = (h_in // rec.cfg.patch, w_in // rec.cfg.patch)
    tag = f'{_weights_tag(rec, args.weights)}_{args.width}x{args.height}_r{rec.resolution}'
    cache = os.path.join(args.cache, tag)
    log(f'probe: weights {args.weights or "shipped"} ({tag}), {args.train} train / {args.test} test scenes, '
        f'{args.width}x{args.height}, model {w_in}x{h_in}, {rec.tokens_per_view} tokens/view x {rec.token_dim} ch')
    train = stack(build_split(rec, TRAIN_SEED0, args.train, os.path.join(cache, 'train'),
                              args.width, args.height, args.min_frac, grid, log))
    test = stack(build_split(rec, TEST_SEED0, args.test, os.path.join(cache, 'test'),
                             args.width, args.height, args.min_frac, grid, log))
    t_tokens = time.perf_counter() - t0
    log(f'  tokens ready ({t_tokens:.0f} s)')

    results, heads = {}, {}
    for key in 'abc':
        log(f'  training head on ({key}) {SETTINGS[key]}')
        head = train_head(setting_data(train, key), grid, rec.token_dim, args.steps, args.batch, args.lr, args.seed, log)
        results[key] = evaluate(head, setting_data(test, key), grid, test['kind'])
        heads[key] = head
    results['prior'] = prior_baseline(train, test, test['kind'])
    results['mask'] = mask_extent_reference(test, test['kind'])

    meta = dict(weights=args.weights or 'shipped', weights_tag=tag, train_scenes=args.train, test_scenes=args.test,
                train_seeds=f'{TRAIN_SEED0}..', test_seeds=f'{TEST_SEED0}..', image=[args.width, args.height],
                resolution=rec.resolution, model_input=[w_in, h_in], grid=list(grid), steps=args.steps, batch=args.batch, lr=args.lr,
                min_frac=args.min_frac, seconds_tokens=round(t_tokens, 1),
                seconds_total=round(time.perf_counter() - t0, 1), threads=args.threads)
    report = dict(meta=meta, settings=SETTINGS, results=results, targets=verdict(results))
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, 'w') as f:
            json.dump(report, f, indent=2)
    if args.save_head:
        save_head(heads['a'], args.save_head, dict(
            setting=SETTINGS['a'], grid=list(grid), token_dim=rec.token_dim, weights_tag=tag,
            test_results=results['a']))
    table = markdown(results, meta)
    log('')
    log(table)
    log('')
    for name, r in report['targets'].items():
        log(f'  {"met " if r["met"] else "MISSED"}  {name}: {r["value"]:.2f}')
    log(f'  ({meta["seconds_total"]:.0f} s in all, {meta["seconds_tokens"]:.0f} s of it tokens; '
        f'json: {args.out})')
    return report


def add_arguments(p):
    p.add_argument('--weights', default=None, help='MAGP weights (default: shipped)')
    p.add_argument('--train', type=int, default=500, help='training scenes (default 500)')
    p.add_argument('--test', type=int, default=100, help='test scenes (default 100)')
    p.add_argument('--width', type=int, default=192)
    p.add_argument('--height', type=int, default=144)
    p.add_argument('--resolution', type=int, default=0,
                   help="the network's input width, as the node's `resolution` parameter (default 0: "
                        "the weights'); patch tokens are this / 16 across")
    p.add_argument('--min-frac', type=float, default=0.01,
                   help='a clicked object covers at least this fraction of view 0 (default 0.01)')
    p.add_argument('--steps', type=int, default=2000)
    p.add_argument('--batch', type=int, default=32)
    p.add_argument('--lr', type=float, default=2e-3)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--threads', type=int, default=1)
    p.add_argument('--cache', default=os.path.join('runs', 'probe'), help='token cache folder')
    p.add_argument('--out', default=os.path.join('runs', 'probe', 'probe.json'), help='JSON report')
    p.add_argument('--save-head', default=None, metavar='PATH',
                   help="save the head trained on (a) (what magp_policy_example loads)")
    return p


def main(argv=None):
    p = add_arguments(argparse.ArgumentParser(prog='python -m magp_ros.training.probe', description=__doc__.split('\n')[0]))
    args = p.parse_args(argv)
    run(args)
    return 0


if __name__ == '__main__':
    sys.exit(main())
