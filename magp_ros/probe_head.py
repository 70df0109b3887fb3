"""The token probe's head: what reads a question (two clicked pixels) out of MAGP's geometry
tokens and answers in metres. Used by `magp_policy_example` at run time; trained and judged by
`magp_ros.training.probe`."""
from __future__ import annotations

import json
import math
import os

import torch
import torch.nn as nn
import torch.nn.functional as F

from magp_ros.policy import METRIC_CHANNELS, MetricGrounding
from magp_ros.weights import DEFAULT_PROBE_WEIGHTS

def fourier_uv(uv, n_freq):
    """(..., 2) normalised image coordinates in [0,1] -> (..., 4*n_freq) sin/cos features."""
    f = (2.0 ** torch.arange(n_freq, dtype=uv.dtype, device=uv.device)) * math.pi
    x = uv[..., :, None] * f                                            # (..., 2, n_freq)
    return torch.cat([x.sin(), x.cos()], -1).flatten(-2)


def token_grid(tokens_per_view, aspect=4 / 3):
    """(rows, cols) of the patch grid for T = 1 + rows*cols tokens, the factorisation nearest
    `aspect` (image width / height)."""
    n = int(tokens_per_view) - 1
    if n < 1:
        raise ValueError(f'tokens_per_view must be >= 2 (camera token + patches), got {tokens_per_view}')
    best = min(((r, n // r) for r in range(1, n + 1) if n % r == 0),
               key=lambda rc: abs(math.log(rc[1] / rc[0] / aspect)))
    return best


def principal_extents(weights, points):
    """weights (B,K,N) summing to 1 over N, points (B,N,3) -> (B,K,3): the square roots of
    the weighted covariance's eigenvalues, ascending (rigid-invariant; uniform samples of a
    segment of length L give L / sqrt(12))."""
    mean = torch.einsum('bkn,bnc->bkc', weights, points)
    rel = points[:, None] - mean[:, :, None]                                               # (B,K,N,3)
    cov = torch.einsum('bkn,bkni,bknj->bkij', weights, rel, rel)
    eig = torch.linalg.eigvalsh(cov + 1e-8 * torch.eye(3, dtype=cov.dtype, device=cov.device))
    return eig.clamp(min=0).add(1e-8).sqrt()


class ProbeHead(nn.Module):
    """Reads geometry tokens (B,V,T,C) and two clicks (B,2,2) in view 0 (normalised u, v) and
    returns metres: 'centre' (B,3) of object 1 in the tokens' frame, 'centre2' (B,3),
    'size' (B,3) object 1's edge lengths (descending) and 'distance' (B,) between the two;
    and 'member_logits' (B,2,V*(T-1)), each patch's membership in each object.

    Learnable query tokens (half per clicked object, tagged with the click) read the tokens
    through MetricGrounding layers. Each query then points at tokens (an attention
    distribution, pulled towards the click in the image and in 3D) and reads their anchors: a
    3D point p and a depth d per object. A membership score per patch (trained on view 0's
    object masks) gathers each object's patches in every view; the extents of its anchors
    along their principal axes, and those of each pointer, are the size cues. The MLP gives,
    per object, how far behind p along camera 0's ray the centre lies and the size, both in
    units of d, and one global scale factor (1 at init; what a head must learn from priors
    when the anchors are not metric). The geometric read-out is equivariant to a rigid change
    of world frame; training changes the frame at random, so the learned parts cannot
    memorise where a scene's objects usually are.

    Tokens get their patch position (Fourier features), a view-0 flag and click heat maps,
    inserted before the metric anchor channels (which MetricGrounding keeps in metres)."""

    def __init__(self, token_dim, dim=64, heads=4, n_queries=8, layers=1, n_freq=5, point_dim=32):
        super().__init__()
        self.config = dict(token_dim=int(token_dim), dim=int(dim), heads=int(heads), n_queries=int(n_queries),
                           layers=int(layers), n_freq=int(n_freq), point_dim=int(point_dim))
        if n_queries % 2:
            raise ValueError(f'n_queries must be even (half per clicked object), got {n_queries}')
        self.n_freq = n_freq
        geo_dim = token_dim + 4 * n_freq + 1 + 4
        feat_dim = geo_dim - METRIC_CHANNELS
        self.queries = nn.Parameter(torch.randn(2, n_queries // 2, dim) * 0.02)
        self.click = nn.Linear(4 * n_freq, dim)
        self.ground = nn.ModuleList([MetricGrounding(dim, geo_dim, heads) for _ in range(layers)])
        self.ffn = nn.ModuleList([nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, 2 * dim), nn.GELU(),
                                                nn.Linear(2 * dim, dim)) for _ in range(layers)])
        self.point_q = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, point_dim))
        self.point_k = nn.Sequential(nn.LayerNorm(feat_dim), nn.Linear(feat_dim, point_dim))
        self.mix = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, 1))
        # pull towards the click per query: some start local, some broad (an object's extent)
        q = n_queries // 2
        self.pull = nn.Parameter(torch.log(torch.expm1(torch.logspace(math.log10(3.0), -1.5, q))).repeat(2))
        self.other_view = nn.Parameter(torch.tensor(-2.0))
        # pull towards the clicked surface point in 3D, in units of its depth (scale-free, so
        # every setting can use it): the pointers can gather an object across both views
        self.near_3d = nn.Parameter(torch.full((n_queries,), -2.0))
        per_obj = dim * q + 3 * q + q * (q - 1) // 2 + 4
        # membership: is a patch part of the clicked object? (its features against the object's
        # queries, and scale-free geometry relative to the clicked point); trained on view 0's
        # masks, it gathers the object in every view, and its points' extents measure the size
        self.member_q = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, point_dim))
        self.member_k = nn.Sequential(nn.LayerNorm(feat_dim), nn.Linear(feat_dim, point_dim))
        self.member = nn.Sequential(nn.Linear(2 * point_dim + 7, 64), nn.GELU(), nn.Linear(64, 64), nn.GELU(),
                                    nn.Linear(64, 1))
        self.out = nn.Sequential(nn.LayerNorm(per_obj), nn.Linear(per_obj, 128), nn.GELU(), nn.Linear(128, 4))
        self.log_scale = nn.Sequential(nn.LayerNorm(dim * n_queries), nn.Linear(dim * n_queries, 1))
        for m in (self.out[-1], self.log_scale[-1]):
            nn.init.zeros_(m.weight)
            nn.init.zeros_(m.bias)

    def geo_features(self, tokens, grid, clicks):
        """tokens (B,V,T,C) -> (B,V,T,C + 4*n_freq + 1 + 4): learned channels, patch position,
        a view-0 flag, a heat map of each click over view 0's patches (two widths), then the
        metric anchors, untouched; and each view-0 patch centre's offset from each click, in
        patches (B,2,N,2)."""
        b, v, t, c = tokens.shape
        rows, cols = grid
        if t != 1 + rows * cols:
            raise ValueError(f'{t} tokens per view do not fit a {rows}x{cols} patch grid + camera token')
        dt, dev = tokens.dtype, tokens.device
        vv, uu = torch.meshgrid((torch.arange(rows, dtype=dt, device=dev) + 0.5) / rows,
                                (torch.arange(cols, dtype=dt, device=dev) + 0.5) / cols, indexing='ij')
        uv = torch.stack([uu, vv], -1).reshape(-1, 2)                                  # (N,2)
        pos = fourier_uv(uv, self.n_freq)                                              # (N,4f)
        pos = torch.cat([torch.zeros_like(pos[:1]), pos], 0)[None, None].expand(b, v, t, -1)
        view0 = torch.zeros(b, v, t, 1, dtype=dt, device=dev)
        view0[:, 0] = 1.0
        # offset and squared distance of each view-0 patch centre to each click, in patches
        offset = (uv[None, None] - clicks[:, :, None]) * torch.tensor([cols, rows], dtype=dt, device=dev)
        d2 = (offset ** 2).sum(-1)
        heat = torch.cat([torch.exp(-d2 / (2 * 0.5 ** 2)), torch.exp(-d2 / (2 * 1.5 ** 2))], 1)   # (B,4,N)
        heat_all = torch.zeros(b, v, t, 4, dtype=dt, device=dev)
        heat_all[:, 0, 1:] = heat.transpose(1, 2)
        m = METRIC_CHANNELS
        return torch.cat([tokens[..., :c - m], pos, view0, heat_all, tokens[..., c - m:]], -1), d2, offset

    def forward(self, tokens, clicks, grid, view_mask=None):
        g, d2, offset = self.geo_features(tokens, grid, clicks)
        b, v, t, _ = g.shape
        m = METRIC_CHANNELS
        h = self.queries[None] + self.click(fourier_uv(clicks, self.n_freq))[:, :, None]   # (B,2,n/2,D)
        h = h.reshape(b, -1, h.shape[-1])
        for ground, ffn in zip(self.ground, self.ffn):
            h = ground(h, g, view_mask)
            h = h + ffn(h)
        # pointers: each query's attention over the patch tokens (not camera tokens)
        keys = self.point_k(g[:, :, 1:, :-m]).reshape(b, v * (t - 1), -1)
        logits = torch.einsum('bqd,bnd->bqn', self.point_q(h), keys) / math.sqrt(keys.shape[-1])
        # start each pointer at its click: a learnable pull towards the clicked patch of view 0
        # (other views: a learnable constant), content decides the rest
        prior = torch.cat([-0.5 * d2, torch.zeros(b, 2, (v - 1) * (t - 1), dtype=g.dtype, device=g.device)], 2)
        q_per = h.shape[1] // 2
        pull = F.softplus(self.pull)[None, :, None]                                           # (1,Q,1)
        other = torch.cat([torch.zeros(t - 1, device=g.device), torch.ones((v - 1) * (t - 1), device=g.device)])
        logits = logits + pull * prior.repeat_interleave(q_per, 1) + self.other_view * other
        anchors = g[:, :, 1:, -m:].reshape(b, v * (t - 1), m)
        # the clicked surface point: view 0's anchors under the narrow heat map
        heat0 = g[:, 0, 1:, -m - 4:-m - 2].transpose(1, 2)                                  # (B,2,N)
        at_click = torch.einsum('bkn,bnc->bkc', heat0, g[:, 0, 1:, -m:]) / heat0.sum(-1, keepdim=True).clamp(min=1e-6)
        near = ((anchors[:, None, :, :3] - at_click[:, :, None, :3]) ** 2).sum(-1)          # (B,2,V*N)
        near = near / at_click[..., 3:].clamp(min=1e-3) ** 2
        logits = logits - F.softplus(self.near_3d)[None, :, None] * near.repeat_interleave(q_per, 1)
        if view_mask is not None:
            keep = torch.as_tensor(view_mask, device=g.device)[:, :, None].expand(b, v, t - 1).reshape(b, -1)
            logits = logits.masked_fill(~keep[:, None], float('-inf'))
        alpha = logits.softmax(-1)
        read = torch.einsum('bqn,bnc->bqc', alpha, anchors)                                  # (B,Q,4)
        spread = principal_extents(alpha, anchors[..., :3])                                  # (B,Q,3)
        ho = h.reshape(b, 2, -1, h.shape[-1])                                                 # (B,2,q,D)
        # membership of every patch in each clicked object, and the extents of its members
        fk = self.member_k(g[:, :, 1:, :-m]).reshape(b, v * (t - 1), -1)                     # (B,N,P)
        fq = self.member_q(ho.mean(2))                                                       # (B,2,P)
        fc = torch.einsum('bkn,bnp->bkp', heat0, fk[:, :t - 1]) / heat0.sum(-1, keepdim=True).clamp(min=1e-6)
        # offset from the click in view 0's patches (0 in the other views, which the flag marks)
        duv = torch.zeros(b, 2, v * (t - 1), 3, dtype=g.dtype, device=g.device)
        duv[:, :, :t - 1, :2] = offset
        duv[:, :, :t - 1, 2] = 1.0
        dist = near.clamp(min=0).sqrt()                                                      # (B,2,N)
        dz = anchors[:, None, :, 3] / at_click[..., 3:].clamp(min=1e-3) - 1.0                 # (B,2,N)
        # each object's own click heat maps (narrow, broad); channels: narrow 1, 2, broad 1, 2
        heat = g[:, :, 1:, -m - 4:-m].reshape(b, v * (t - 1), 2, 2).permute(0, 3, 1, 2)     # (B,2,N,2)
        mem_in = torch.cat([fk[:, None] * fq[:, :, None], fk[:, None] * fc[:, :, None],
                            torch.log(dist + 1e-2)[..., None], dz.clamp(-5, 5)[..., None], heat, duv], -1)  # (B,2,N,2P+7)
        member_logits = self.member(mem_in)[..., 0]                                          # (B,2,N)
        wm = torch.sigmoid(member_logits)
        if view_mask is not None:
            wm = wm * keep[:, None].to(wm.dtype)
        mass = wm.sum(-1, keepdim=True)                                                      # (B,2,1)
        mext = principal_extents(wm / mass.clamp(min=1e-6), anchors[..., :3])                # (B,2,3)
        w = self.mix(ho).softmax(2)                                                           # (B,2,q,1)
        pts = read[..., :3].reshape(b, 2, -1, 3)
        read = (w * read.reshape(b, 2, -1, m)).sum(2)                                         # (B,2,4)
        p, d = read[..., :3], read[..., 3:].clamp(min=1e-3)
        # rigid-invariant, scale-free shape cues: spreads and pointer-to-pointer distances / d
        iu = torch.triu_indices(pts.shape[2], pts.shape[2], 1, device=g.device)
        pair = (pts[:, :, :, None] - pts[:, :, None]).norm(dim=-1)[:, :, iu[0], iu[1]]        # (B,2,q(q-1)/2)
        shape = torch.log(torch.cat([spread.reshape(b, 2, -1), pair, mext], -1) / d + 1e-2)
        shape = torch.cat([shape, torch.log(mass + 1.0)], -1)                                 # (B,2,3q+q(q-1)/2+4)
        y = self.out(torch.cat([ho.flatten(2), shape], -1))                                   # (B,2,4)
        cam0 = g[:, 0, 0, -m:-1]                                                              # camera 0 centre
        ray = F.normalize(p - cam0[:, None], dim=-1)
        scale = self.log_scale(h.flatten(1)).exp()[:, :, None]                                # (B,1,1)
        centre = scale * (p + y[..., :1] * d * ray)
        size = scale[:, 0] * d[:, 0] * (y[:, 0, 1:] - 2.0).exp()
        return {'centre': centre[:, 0], 'centre2': centre[:, 1], 'size': size,
                'distance': (centre[:, 0] - centre[:, 1]).norm(dim=-1), 'member_logits': member_logits}


def save_head(head, path, meta):
    from safetensors.torch import save_file

    md = {'config': json.dumps(head.config), **{k: json.dumps(v) for k, v in meta.items()}}
    save_file({k: v.detach().contiguous() for k, v in head.state_dict().items()}, path, metadata=md)


def load_head(path=None):
    """-> (ProbeHead in eval mode, metadata dict) from a probe safetensors file. Tensors that do
    not fit the head its config describes raise `magp_ros.weights.WeightsError` naming them."""
    from safetensors import safe_open

    path = path or DEFAULT_PROBE_WEIGHTS
    if not os.path.isfile(path):
        raise FileNotFoundError(f'probe head weights not found: {path} (make them with '
                                f'`python -m magp_ros.training.probe --save-head {path}`)')
    with safe_open(path, framework='pt') as f:
        md = f.metadata() or {}
        state = {k: f.get_tensor(k) for k in f.keys()}
    if 'config' not in md:
        raise ValueError(f'{path}: no head config in the safetensors metadata; not a probe head file')
    from magp_ros.weights import check_state

    head = ProbeHead(**json.loads(md['config']))
    check_state(state, {k: (tuple(v.shape), v.dtype) for k, v in head.state_dict().items()}, path)
    head.load_state_dict(state)
    meta = {k: json.loads(v) for k, v in md.items() if k != 'config'}
    return head.eval(), meta
