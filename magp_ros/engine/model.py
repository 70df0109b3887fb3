"""MAGP: Metric-Aware Geometry Perception, sized for a 2-core CPU.

One transformer takes V views and, per view and when available, intrinsics K, a camera-to-world
pose and a depth map; it returns metric depth (+ confidence), intrinsics, poses and the geometry
tokens. Layout follows VGGT (aggregator + heads) and nanoGPT (one readable file).

Shapes: B batch, V views, H x W model input (multiples of `patch`), N = (H/p)*(W/p) patch
tokens per view, T = 1 + N tokens per view (camera token first), C = `dim`.

Metric scale. Translations and depths enter divided by a scale s. With no metric evidence
s = mu = 10 m (the method's fixed, scene-independent constant). With metric evidence the model
also divides by a scale measured from those inputs (median given depth, else the posed rig's
mean baseline) and multiplies it back at the end, so f(I, K, R, a*t, a*D) = a * f(I, K, R, t, D)
holds exactly (up to float rounding), not only inside the range MSEA training covered. A learned
"scale mode" embedding tells the network which unit it is working in.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from magp_ros.engine.tuning import TUNING

MU = 10.0  # metres; the method's fixed normaliser for translations and depths

SCALE_MU, SCALE_DEPTH, SCALE_BASELINE = 0, 1, 2


@dataclass
class MAGPConfig:
    patch: int = 16
    dim: int = 128
    heads: int = 4
    frame_blocks: int = 2        # early blocks: attention within each view only
    alternating_blocks: int = 6  # then cross-view / within-view alternating
    mlp_ratio: float = 3.0
    mu: float = MU
    sweep_planes: int = 40       # plane-sweep depth hypotheses (log-spaced, in units of s)
    sweep_near: float = 0.2
    sweep_far: float = 40.0
    sweep_stride: int = 2        # plane sweep runs at 1/stride of the model input
    head_dim: int = 32           # DPT head width
    min_baseline: float = 1e-3   # metres; a smaller rig baseline carries no scale

    def to_dict(self):
        return asdict(self)


# --------------------------------------------------------------------------- geometry helpers

def rotation_6d_to_matrix(x):
    """(..., 6) -> (..., 3, 3), Gram-Schmidt on two columns (Zhou et al. 2019)."""
    a, b = x[..., :3], x[..., 3:]
    c1 = F.normalize(a, dim=-1)
    c2 = F.normalize(b - (c1 * b).sum(-1, keepdim=True) * c1, dim=-1)
    c3 = torch.cross(c1, c2, dim=-1)
    return torch.stack([c1, c2, c3], dim=-1)


def pixel_grid(h, w, stride, device):
    """Pixel-centre coordinates (u, v) in model-input pixels of an (h, w) grid subsampled by
    `stride`: returns (h, w, 2)."""
    v = (torch.arange(h, device=device, dtype=torch.float32) + 0.5) * stride - 0.5
    u = (torch.arange(w, device=device, dtype=torch.float32) + 0.5) * stride - 0.5
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    return torch.stack([uu, vv], dim=-1)


def sincos_2d(h, w, dim, device):
    """Resolution-agnostic 2D sin-cos position embedding on [0,1]^2: (h*w, dim)."""
    y, x = torch.meshgrid(torch.linspace(0, 1, h, device=device), torch.linspace(0, 1, w, device=device), indexing="ij")
    n = dim // 4
    freq = torch.exp(torch.arange(n, device=device) * (-math.log(100.0) / max(n - 1, 1))) * math.pi * 8
    px = x.reshape(-1, 1) * freq
    py = y.reshape(-1, 1) * freq
    return torch.cat([px.sin(), px.cos(), py.sin(), py.cos()], dim=1)


def masked_median(x, mask):
    """Median of x[mask] per batch row: x, mask (B, ...) -> (B,), NaN where mask is empty."""
    b = x.shape[0]
    x = x.reshape(b, -1)
    mask = mask.reshape(b, -1)
    out = torch.full((b,), float("nan"), dtype=x.dtype, device=x.device)
    for i in range(b):
        vals = x[i][mask[i]]
        if vals.numel():
            out[i] = vals.median()
    return out


def metric_scale(cam_to_world, pose_mask, depth, depth_mask, cfg):
    """The unit s (metres) each sample is processed in, and which evidence set it.

    depth given anywhere -> median valid depth; else >= 2 posed views with a real baseline ->
    mean distance of the posed centres from the reference view; else mu. Returns s (B,),
    mode (B,) long and the reference view index (B,) long (first posed view, else 0).
    """
    b, v = pose_mask.shape
    ref = torch.where(pose_mask.any(1), pose_mask.float().argmax(1), torch.zeros_like(pose_mask[:, 0], dtype=torch.long))
    s = torch.full((b,), cfg.mu, device=depth.device)
    mode = torch.full((b,), SCALE_MU, dtype=torch.long, device=depth.device)

    centres = cam_to_world[:, :, :3, 3]                                        # (B,V,3)
    c_ref = centres[torch.arange(b, device=ref.device), ref]                   # (B,3)
    dist = (centres - c_ref[:, None]).norm(dim=-1)                             # (B,V)
    others = pose_mask.clone()
    others[torch.arange(b, device=ref.device), ref] = False
    n_others = others.sum(1)
    baseline = (dist * others).sum(1) / n_others.clamp(min=1)
    has_base = (n_others >= 1) & (baseline > cfg.min_baseline)
    s = torch.where(has_base, baseline, s)
    mode = torch.where(has_base, torch.full_like(mode, SCALE_BASELINE), mode)

    med = masked_median(depth, depth_mask)
    has_depth = ~torch.isnan(med)
    s = torch.where(has_depth, torch.nan_to_num(med, nan=1.0), s)
    mode = torch.where(has_depth, torch.full_like(mode, SCALE_DEPTH), mode)
    return s, mode, ref


def relative_poses(cam_to_world, ref):
    """Poses in the reference view's camera frame: (B,V,4,4)."""
    b = cam_to_world.shape[0]
    T_ref = cam_to_world[torch.arange(b, device=ref.device), ref]              # (B,4,4)
    return torch.linalg.inv(T_ref)[:, None] @ cam_to_world


def fill_depth(logd, mask, levels=6):
    """Fill missing log-depth by normalised convolution over a pyramid: each pixel takes the
    finest level with support. logd, mask (B,1,H,W) -> filled (B,1,H,W), level (B,1,H,W) in
    [0,1] (0 = measured, 1 = coarsest fill), a cheap 'how far is the evidence' cue."""
    out = torch.where(mask, logd, torch.zeros_like(logd))
    found = mask.clone()
    level = torch.zeros_like(logd)
    m = mask.float()
    num, den = logd * m, m
    h, w = logd.shape[-2:]
    for k in range(1, levels + 1):
        f = 2 ** k
        if h // f < 1 or w // f < 1:
            break
        n = F.avg_pool2d(num, f, f, ceil_mode=True)
        d = F.avg_pool2d(den, f, f, ceil_mode=True)
        est = F.interpolate(n / d.clamp(min=1e-6), size=(h, w), mode="bilinear", align_corners=False)
        sup = F.interpolate((d > 0).float(), size=(h, w), mode="bilinear", align_corners=False) > 0.999
        new = sup & ~found
        out = torch.where(new, est, out)
        level = torch.where(new, torch.full_like(level, k / levels), level)
        found = found | new
    # anything still empty (no depth at all in the view): global mean
    tot = num.sum((-2, -1), keepdim=True) / den.sum((-2, -1), keepdim=True).clamp(min=1e-6)
    out = torch.where(found, out, tot.expand_as(out))
    level = torch.where(found, level, torch.ones_like(level))
    return out, level


# --------------------------------------------------------------------------- encoders

class PatchEmbed(nn.Module):
    """Image -> patch tokens: (B*V,3,H,W) -> (B*V,N,C)."""

    def __init__(self, cfg, in_ch=3):
        super().__init__()
        self.proj = nn.Conv2d(in_ch, cfg.dim, cfg.patch, cfg.patch)

    def forward(self, x):
        return self.proj(x).flatten(2).transpose(1, 2)


class CameraEncoder(nn.Module):
    """Camera parameters -> one camera token per view (small MLP), plus a per-patch ray
    embedding (direction and Plücker moment in the reference frame) so the network sees the
    geometry of every patch, not just one summary token."""

    def __init__(self, cfg):
        super().__init__()
        # fx/W, fy/H, cx/W, cy/H, R (9), t/s (3), has_K, has_pose
        self.mlp = nn.Sequential(nn.Linear(18, cfg.dim), nn.GELU(), nn.Linear(cfg.dim, cfg.dim))
        self.rays = nn.Linear(8, cfg.dim)

    def forward(self, K_n, R_rel, t_rel, k_mask, p_mask, rays):
        kp = k_mask.float()[..., None]
        pp = p_mask.float()[..., None]
        intr = torch.stack([K_n[..., 0, 0], K_n[..., 1, 1], K_n[..., 0, 2], K_n[..., 1, 2]], -1)
        feats = torch.cat([intr * kp, R_rel.flatten(-2) * pp, t_rel * pp, kp, pp], -1)
        return self.mlp(feats), self.rays(rays)                               # (B,V,C), (B,V,N,C)


class DepthEncoder(nn.Module):
    """Depth / s -> patch embedding, added to the image tokens."""

    def __init__(self, cfg):
        super().__init__()
        self.proj = nn.Conv2d(3, cfg.dim, cfg.patch, cfg.patch)

    def forward(self, logd_filled, mask, level):
        return self.proj(torch.cat([logd_filled, mask.float(), level], 1)).flatten(2).transpose(1, 2)


class PlaneSweep(nn.Module):
    """Multi-view plane-sweep cost from the given poses (the triangulation cue one camera token
    cannot carry). For every depth plane (log-spaced, in units of s) each source view's grey
    image is warped into the reference view through the plane's homography, and the two are
    compared by ZNCC over k x k windows (box filters). Warping the image, not patch features,
    keeps the window geometry right under the large viewpoint changes of head + wrist rigs.
    Fixed features: they need no training to be right."""

    def __init__(self, cfg, window=5):
        super().__init__()
        self.cfg = cfg
        self.window = window
        planes = torch.exp(torch.linspace(math.log(cfg.sweep_near), math.log(cfg.sweep_far), cfg.sweep_planes))
        self.register_buffer("planes", planes, persistent=False)
        self.temperature = nn.Parameter(torch.tensor(20.0))

    def box(self, x):
        """k x k mean with replicate padding, (N,C,h,w) -> same: what
        F.avg_pool2d(F.pad(x, (k // 2,) * 4, mode="replicate"), k, 1) gives, up to float
        rounding, as two 1D passes of shifted-slice sums: k + k adds per pixel, not k * k
        (~5x faster on the sweep's (40,1,72,96) tensors)."""
        k, p = self.window, self.window // 2
        *lead, h, w = x.shape
        wo, ho = w + 2 * p - k + 1, h + 2 * p - k + 1
        xp = torch.cat([x[..., :1].expand(*lead, h, p), x, x[..., -1:].expand(*lead, h, p)], -1)
        s = xp[..., :wo] + xp[..., 1:1 + wo] if k > 1 else xp[..., :wo].clone()
        for i in range(2, k):
            s += xp[..., i:i + wo]
        sp = torch.cat([s[..., :1, :].expand(*lead, p, wo), s, s[..., -1:, :].expand(*lead, p, wo)], -2)
        t = sp[..., :ho, :] + sp[..., 1:1 + ho, :] if k > 1 else sp[..., :ho, :].clone()
        for i in range(2, k):
            t += sp[..., i:i + ho, :]
        return t.div_(k * k)

    @staticmethod
    def consistent(logd, K, T_rel, sweep_mask, pix, st, H, W, tol=TUNING.sweep_lr_tol):
        """(B,V,1,h,w) bool: the pixel's sweep depth, carried into another swept view, agrees
        within tol with that view's own sweep depth there (a left-right check: wide-baseline
        and repeated-texture mismatches rarely agree both ways)."""
        b, v, _, h, w = logd.shape
        depth = torch.exp(logd[:, :, 0])                                        # (B,V,h,w)
        out = torch.zeros(b, v, h, w, dtype=torch.bool, device=logd.device)
        for i in range(v):
            X = (pix @ torch.linalg.inv(K[:, i]).transpose(1, 2)) * depth[:, i].reshape(b, -1, 1)  # (B,hw,3)
            for j in range(v):
                if i == j:
                    continue
                pair = (sweep_mask[:, i] & sweep_mask[:, j]).view(b, 1, 1)
                T_ji = torch.linalg.inv(T_rel[:, j]) @ T_rel[:, i]
                Xj = X @ T_ji[:, :3, :3].transpose(1, 2) + T_ji[:, None, :3, 3]
                pj = Xj @ K[:, j].transpose(1, 2)
                z = pj[..., 2]
                uv = pj[..., :2] / z[..., None].clamp(min=1e-6)
                grid = torch.stack([(uv[..., 0] + 0.5) / W * 2 - 1, (uv[..., 1] + 0.5) / H * 2 - 1], -1)
                dj = F.grid_sample(depth[:, j, None], grid.view(b, h, w, 2), mode="nearest", align_corners=False)[:, 0]
                ok = (z.view(b, h, w) > 0) & (grid.abs() <= 1).all(-1).view(b, h, w)
                ok &= ((dj / z.view(b, h, w).clamp(min=1e-6)).log().abs() < math.log(1 + tol)) & pair
                out[:, i] |= ok
        return out[:, :, None]

    def forward(self, images, K, T_rel, sweep_mask):
        """images (B,V,3,H,W); K (B,V,3,3) model pixels; T_rel (B,V,4,4) camera->ref with t in
        units of s; sweep_mask (B,V) views taking part. Returns cost (B,V,D,h,w) (0 where not
        swept), log-depth estimate (B,V,1,h,w), confidence (B,V,1,h,w) and `reliable`
        (B,V,1,h,w) bool: a sharp, unambiguous, textured match."""
        cfg = self.cfg
        b, v, _, H, W = images.shape
        st = cfg.sweep_stride
        h, w = H // st, W // st
        D = self.planes.numel()
        grey = F.avg_pool2d(images.float().mean(2, keepdim=True).flatten(0, 1), st).view(b, v, 1, h, w)
        mean = self.box(grey.flatten(0, 1))
        var = (self.box(grey.flatten(0, 1) ** 2) - mean ** 2).clamp(min=0).view(b, v, 1, h, w)
        mean = mean.view(b, v, 1, h, w)
        uv = pixel_grid(h, w, st, images.device)                               # (h,w,2)
        pix = torch.cat([uv, torch.ones_like(uv[..., :1])], -1).reshape(-1, 3)  # (hw,3)
        K = K.float()
        T_rel = T_rel.float()
        total = images.new_zeros(b, v, D, h, w, dtype=torch.float32)
        count = images.new_zeros(b, v, D, h, w, dtype=torch.float32)
        for i in range(v):
            rays = pix @ torch.linalg.inv(K[:, i]).transpose(1, 2)             # (B,hw,3)
            Xi = rays[:, None] * self.planes[None, :, None, None]              # (B,D,hw,3)
            a = grey[:, i].expand(b, D, h, w).reshape(b * D, 1, h, w)
            ma, va = mean[:, i].expand(b, D, h, w).reshape(b * D, 1, h, w), var[:, i].expand(b, D, h, w).reshape(b * D, 1, h, w)
            for j in range(v):
                if i == j:
                    continue
                pair = sweep_mask[:, i] & sweep_mask[:, j]
                if not pair.any():
                    continue
                T_ji = torch.linalg.inv(T_rel[:, j]) @ T_rel[:, i]             # i -> j
                Xj = Xi @ T_ji[:, None, :3, :3].transpose(-1, -2) + T_ji[:, None, None, :3, 3]
                pj = Xj @ K[:, j, None].transpose(-1, -2)
                z = pj[..., 2]
                uvj = pj[..., :2] / z[..., None].clamp(min=1e-6)
                gx = (uvj[..., 0] + 0.5) / W * 2 - 1
                gy = (uvj[..., 1] + 0.5) / H * 2 - 1
                ok = ((z > 1e-6) & (gx.abs() <= 1) & (gy.abs() <= 1)).float().view(b * D, 1, h, w)
                grid = torch.stack([gx, gy], -1).view(b * D, h, w, 2)
                src = grey[:, j].expand(b, D, h, w).reshape(b * D, 1, h, w)
                wj = F.grid_sample(src, grid, mode="bilinear", padding_mode="border", align_corners=False)
                mb = self.box(wj)
                vb = (self.box(wj * wj) - mb * mb).clamp(min=0)
                zncc = (self.box(a * wj) - ma * mb) / torch.sqrt(va * vb + 1e-6)
                ok = (self.box(ok) > 0.999).float() * pair.float().repeat_interleave(D).view(b * D, 1, 1, 1)
                total[:, i] += (zncc * ok).view(b, D, h, w)
                count[:, i] += ok.view(b, D, h, w)
        seen = count > 0
        cost = torch.where(seen, total / count.clamp(min=1), torch.full_like(total, -1.0))
        prob = torch.softmax(cost * self.temperature, dim=2)
        logd = (prob * self.planes.log().view(1, 1, D, 1, 1)).sum(2, keepdim=True)
        best, idx = cost.max(2, keepdim=True)
        # the runner-up outside the winner's neighbourhood: a repeated texture gives two peaks
        far = (torch.arange(D, device=images.device).view(1, 1, D, 1, 1) - idx).abs() > TUNING.sweep_peak_planes
        second = torch.where(far, cost, torch.full_like(cost, -1.0)).max(2, keepdim=True).values
        on = sweep_mask.view(b, v, 1, 1, 1)
        reliable = ((best > TUNING.sweep_min_zncc) & (best - second > TUNING.sweep_min_margin)
                    & (var > TUNING.sweep_min_var) & on)
        reliable &= self.consistent(logd, K, T_rel, sweep_mask, pix, st, H, W)
        conf = prob.max(2, keepdim=True).values
        onf = on.float()
        return torch.where(seen, cost, torch.zeros_like(cost)) * onf, logd * onf, conf * onf, reliable


# --------------------------------------------------------------------------- transformer

class Attention(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        self.heads = cfg.heads
        self.qkv = nn.Linear(cfg.dim, 3 * cfg.dim)
        self.proj = nn.Linear(cfg.dim, cfg.dim)

    def forward(self, x):                                                       # (B',L,C)
        b, n, c = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(q, k, v)                             # fused attention
        return self.proj(y.transpose(1, 2).reshape(b, n, c))


class Block(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        self.norm1 = nn.LayerNorm(cfg.dim)
        self.attn = Attention(cfg)
        self.norm2 = nn.LayerNorm(cfg.dim)
        hidden = int(cfg.dim * cfg.mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(cfg.dim, hidden), nn.GELU(), nn.Linear(hidden, cfg.dim))

    def forward(self, x):
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class AlternatingAttention(nn.Module):
    """Frame blocks first, then cross-view ('global') and within-view blocks alternating.
    Tokens (B,V,T,C); frame attention sees (B*V,T,C), global attention (B,V*T,C)."""

    def __init__(self, cfg):
        super().__init__()
        kinds = ["frame"] * cfg.frame_blocks
        kinds += ["global" if i % 2 == 0 else "frame" for i in range(cfg.alternating_blocks)]
        self.kinds = kinds
        self.blocks = nn.ModuleList(Block(cfg) for _ in kinds)
        n = len(kinds)
        self.taps = sorted({max(0, n // 4 - 1), max(0, n // 2 - 1), max(0, 3 * n // 4 - 1), n - 1})

    def forward(self, x):
        b, v, t, c = x.shape
        taps = []
        for i, (kind, blk) in enumerate(zip(self.kinds, self.blocks)):
            if kind == "frame":
                x = blk(x.reshape(b * v, t, c)).view(b, v, t, c)
            else:
                x = blk(x.reshape(b, v * t, c)).view(b, v, t, c)
            if i in self.taps:
                taps.append(x)
        return x, taps


# --------------------------------------------------------------------------- heads

class GELU(nn.GELU):
    """nn.GELU that walks a channels-last map in its memory order: on the strided NCHW view
    PyTorch's CPU kernel is not vectorised (1 thread, 2 views at the default size: 43 -> 37 ms
    a Reconstructor call). Same function; bf16 results differ in the last bit (<1e-5)."""

    def forward(self, x):
        if x.dim() == 4 and x.is_contiguous(memory_format=torch.channels_last):
            return F.gelu(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)
        return F.gelu(x)


def conv_block(cin, cout):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), GELU(), nn.Conv2d(cout, cout, 3, padding=1), GELU())


class DPTHead(nn.Module):
    """DPT-style dense head: tapped token layers reassembled into maps and fused coarse to
    fine, then refined at full resolution with the colour image and the depth prior (filled
    input depth or plane-sweep estimate). Predicts a log-depth correction to the prior, so given
    depth passes through at pixel precision, and a confidence. (The Reconstructor applies the
    correction to the rig's samples only; a view given depth keeps its prior.)"""

    def __init__(self, cfg, n_taps):
        super().__init__()
        c = cfg.head_dim
        self.reassemble = nn.ModuleList(nn.Linear(cfg.dim, c) for _ in range(n_taps))
        self.fuse16 = conv_block(c * n_taps, c)
        self.fuse4 = conv_block(c + 3 + 4, c)        # + rgb, prior (log, level, avail), sweep conf
        self.fuse2 = conv_block(c + 3 + 3, c // 2)
        self.out = nn.Sequential(nn.Conv2d(c // 2 + 3 + 3, c // 2, 3, padding=1), GELU(), nn.Conv2d(c // 2, 2, 3, padding=1))
        nn.init.zeros_(self.out[-1].weight)
        nn.init.zeros_(self.out[-1].bias)

    def forward(self, taps, hp, wp, rgb, prior, sweep_conf):
        """taps: list of (BV,N,C); rgb (BV,3,H,W); prior (BV,3,H,W) = (log-depth, level, avail);
        sweep_conf (BV,1,H,W). Returns log-depth (BV,1,H,W), confidence logit (BV,1,H,W)."""
        bv = rgb.shape[0]
        H, W = rgb.shape[-2:]
        # channels-last (NHWC) maps: with the weights in that format too (`Reconstructor` does
        # it) these convolutions run ~2x faster in fp32 on CPU; the same numbers otherwise
        cl = torch.channels_last
        rgb, prior, sweep_conf = (z.contiguous(memory_format=cl) for z in (rgb, prior, sweep_conf))
        maps = [r(t).transpose(1, 2).reshape(bv, -1, hp, wp) for r, t in zip(self.reassemble, taps)]
        x = self.fuse16(torch.cat(maps, 1).contiguous(memory_format=cl))

        def at(z, size, mode="bilinear"):
            if z.shape[-2:] == size:
                return z
            if mode == "area":
                return F.adaptive_avg_pool2d(z, size)
            # fp32: bilinear upsampling of bf16 maps is twice as slow on CPU
            return F.interpolate(z.float(), size=size, mode=mode, align_corners=False)

        s4 = (H // 4, W // 4)
        x = self.fuse4(torch.cat([at(x, s4), at(rgb, s4, "area"), at(prior, s4, "area"), at(sweep_conf, s4, "area")], 1))
        s2 = (H // 2, W // 2)
        x = self.fuse2(torch.cat([at(x, s2), at(rgb, s2, "area"), at(prior, s2, "area")], 1))
        x = self.out[1](self.out[0](torch.cat([at(x, (H, W)), rgb, prior], 1)))
        with torch.autocast(x.device.type, enabled=False):  # bf16 would quantise the output to ~0.4 %
            x = self.out[2](x.float())
        logd = prior[:, :1] * prior[:, 2:3] + x[:, :1]
        return logd, x[:, 1:2]


class CameraHead(nn.Module):
    """Camera token -> intrinsics (log fx/W, log fy/H, cx/W, cy/H) and the pose relative to the
    reference view (6D rotation, translation in units of s)."""

    def __init__(self, cfg):
        super().__init__()
        self.mlp = nn.Sequential(nn.LayerNorm(cfg.dim), nn.Linear(cfg.dim, cfg.dim), nn.GELU(), nn.Linear(cfg.dim, 13))
        with torch.no_grad():
            self.mlp[-1].weight.mul_(0.01)
            self.mlp[-1].bias.copy_(torch.tensor([0.0, 0.0, 0.5, 0.5, 1, 0, 0, 0, 1, 0, 0, 0, 0]))

    def forward(self, cam_tok):
        y = self.mlp(cam_tok)
        return y[..., :4], rotation_6d_to_matrix(y[..., 4:10]), y[..., 10:13]


# --------------------------------------------------------------------------- the model

class MAGP(nn.Module):
    def __init__(self, cfg: MAGPConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or MAGPConfig()
        self.patch_embed = PatchEmbed(cfg)
        self.camera_encoder = CameraEncoder(cfg)
        self.depth_encoder = DepthEncoder(cfg)
        self.plane_sweep = PlaneSweep(cfg)
        self.sweep_embed = nn.Linear(cfg.sweep_planes + 1, cfg.dim)
        # shared learnable placeholders for a view's missing camera / depth
        self.camera_placeholder = nn.Parameter(torch.zeros(cfg.dim))
        self.depth_placeholder = nn.Parameter(torch.zeros(cfg.dim))
        self.scale_mode = nn.Embedding(3, cfg.dim)
        self.aggregator = AlternatingAttention(cfg)
        self.norm = nn.LayerNorm(cfg.dim)
        self.dpt_head = DPTHead(cfg, len(self.aggregator.taps))
        self.camera_head = CameraHead(cfg)
        nn.init.normal_(self.camera_placeholder, std=0.02)
        nn.init.normal_(self.depth_placeholder, std=0.02)
        nn.init.normal_(self.scale_mode.weight, std=0.02)
        self.register_buffer("rgb_mean", torch.tensor([0.45, 0.45, 0.45]).view(1, 1, 3, 1, 1), persistent=False)
        self.register_buffer("rgb_std", torch.tensor([0.25, 0.25, 0.25]).view(1, 1, 3, 1, 1), persistent=False)

    @staticmethod
    def triangulated_shift(logd, sweep_logd, reliable, has_depth, min_fraction=TUNING.shift_min_fraction):
        """Log-scale shift (B,V,1,1) that puts views without given depth on the scale the plane
        sweep triangulated: the median of (sweep - network) log depth over reliable matches of
        all such views of a sample. The network gives the shape, the given poses the scale; the
        median ignores the sweep's outliers. Zero where there is too little to go on."""
        b, v, H, W = logd.shape
        if not bool(reliable.any()):
            return logd.new_zeros(b, v, 1, 1)
        rel = F.interpolate(reliable.flatten(0, 1).float(), size=(H, W), mode="nearest").view(b, v, H, W) > 0.5
        sw = F.interpolate(sweep_logd.flatten(0, 1), size=(H, W), mode="bilinear", align_corners=False).view(b, v, H, W)
        rel = rel & ~has_depth[..., None, None]
        diff = (sw - logd).detach()
        out = logd.new_zeros(b, v, 1, 1)
        for i in range(b):
            m = rel[i]
            if m.float().mean() >= min_fraction and m.sum() >= TUNING.shift_min_pixels:
                out[i] = diff[i][m].median()
        return out * (~has_depth).float()[..., None, None]

    def forward(self, images, K, k_mask, cam_to_world, pose_mask, depth, depth_prior=None, prior_dist=None):
        """images (B,V,3,H,W) in [0,1]; K (B,V,3,3) model-input pixels (ignored where not
        k_mask (B,V)); cam_to_world (B,V,4,4) metres (ignored where not pose_mask (B,V));
        depth (B,V,H,W) metres, <= 0 or NaN invalid. depth_prior (B,V,H,W) metres: the given
        depth completed by `magp_ros.engine.rig.fill.depth_prior` (<= 0 where a view has none), with
        prior_dist (B,V,H,W) the pixel distance to the nearest measurement; without them a
        coarser pyramid fill is used.

        Returns dict: depth (B,V,H,W) m, conf (B,V,H,W), K (B,V,3,3), cam_to_world (B,V,4,4)
        in the reference view's frame with metric translation, tokens (B,V,T,C), scale (B,),
        scale_mode (B,), ref (B,), log_depth (B,V,H,W) in units of s, and the raw camera head."""
        cfg = self.cfg
        b, v, _, H, W = images.shape
        p = cfg.patch
        hp, wp = H // p, W // p
        dev = images.device
        depth = torch.nan_to_num(depth, nan=0.0)
        dmask = depth > 0
        s, mode, ref = metric_scale(cam_to_world, pose_mask, depth, dmask, cfg)
        sv = s.view(b, 1, 1, 1)

        # geometry in fp32 even under bf16 autocast, as in training: autocast would run these
        # matmuls in bf16 and round the poses the plane sweep warps with to 3 digits
        with torch.autocast(dev.type, enabled=False):
            # poses in the reference frame, translations in units of s
            T_rel = relative_poses(cam_to_world, ref)
            T_rel = torch.where(pose_mask[..., None, None], T_rel, torch.eye(4, device=dev).expand_as(T_rel))
            T_rel = torch.cat([T_rel[..., :3, :3], T_rel[..., :3, 3:] / s.view(b, 1, 1, 1)], -1)
            T_rel = torch.cat([T_rel, torch.tensor([0, 0, 0, 1.0], device=dev).expand(b, v, 1, 4)], -2)
            K = torch.where(k_mask[..., None, None], K, torch.eye(3, device=dev).expand_as(K))
            size = torch.tensor([W, H, 1.0], device=dev)
            K_n = K / size.view(3, 1)                                           # rows / (W, H, 1)

            # per-patch rays: direction and Plücker moment in the reference frame
            uv = pixel_grid(hp, wp, p, dev).reshape(-1, 2)
            pix = torch.cat([uv, torch.ones_like(uv[:, :1])], -1)              # (N,3)
            dirs = F.normalize(pix @ torch.linalg.inv(K).transpose(-1, -2), dim=-1)  # (B,V,N,3) cam
            R_rel, t_rel = T_rel[..., :3, :3], T_rel[..., :3, 3]
            pm = pose_mask[..., None, None].float()
            dirs_ref = dirs @ R_rel.transpose(-1, -2)
            dirs_w = dirs_ref * pm + dirs * (1 - pm)
            moment = torch.cross(t_rel[:, :, None].expand_as(dirs_w), dirs_w, dim=-1) * pm
            km = k_mask[..., None, None].float()
            rays = torch.cat([dirs_w * km, moment * km, km.expand(b, v, hp * wp, 1), pm.expand(b, v, hp * wp, 1)], -1)

        # ---- tokens: image patches + position + rays + depth + plane sweep + scale mode
        x = (images - self.rgb_mean) / self.rgb_std
        tok = self.patch_embed(x.flatten(0, 1)).view(b, v, hp * wp, -1)
        tok = tok + sincos_2d(hp, wp, cfg.dim, dev)
        cam_tok, ray_tok = self.camera_encoder(K_n, R_rel, t_rel, k_mask, pose_mask, rays)
        has_cam = (k_mask | pose_mask)[..., None]
        cam_tok = torch.where(has_cam, cam_tok, self.camera_placeholder.expand_as(cam_tok))
        tok = tok + ray_tok

        logd_in = torch.log(depth.clamp(min=1e-6) / sv)
        if depth_prior is None:
            logd_fill, level = fill_depth(logd_in.flatten(0, 1)[:, None], dmask.flatten(0, 1)[:, None])
        else:
            logd_fill = torch.log(depth_prior.clamp(min=1e-6) / sv).flatten(0, 1)[:, None]
            level = (prior_dist / (W / 8)).clamp(max=1).flatten(0, 1)[:, None]
        has_depth = dmask.flatten(2).any(-1)                                    # (B,V)
        d_tok = self.depth_encoder(logd_fill, dmask.flatten(0, 1)[:, None], level).view(b, v, hp * wp, -1)
        tok = tok + torch.where(has_depth[..., None, None], d_tok, self.depth_placeholder.expand_as(d_tok))

        kp = k_mask & pose_mask
        sweep_mask = kp & (kp.sum(1, keepdim=True) >= 2)                       # needs >= 2 posed views
        # the sweep only informs views without depth (with depth in every view its cost moved
        # the held-out hole-filling error by < 0.01 %): RGB-D rigs skip its O(V^2) warps
        if (sweep_mask & ~has_depth).any():
            with torch.autocast(dev.type, enabled=False):     # geometry stays fp32 under bf16
                cost, sweep_logd, sweep_conf, reliable = self.plane_sweep(images, K, T_rel, sweep_mask)
            cost_p = F.adaptive_avg_pool2d(cost.flatten(0, 1), (hp, wp)).flatten(2).transpose(1, 2)
        else:  # nothing to triangulate, or every posed view has depth: zeros, at the sizes used
            cost = None
            cost_p = images.new_zeros(b * v, hp * wp, cfg.sweep_planes)
            sweep_logd = sweep_conf = images.new_zeros(b, v, 1, H, W)
            reliable = torch.zeros_like(sweep_logd, dtype=torch.bool)
        flag = sweep_mask.flatten()[:, None, None].float().expand(-1, hp * wp, 1)
        tok = tok + self.sweep_embed(torch.cat([cost_p, flag], -1)).view(b, v, hp * wp, -1)

        tok = torch.cat([cam_tok[:, :, None], tok], 2)                          # (B,V,T,C)
        tok = tok + self.scale_mode(mode)[:, None, None]
        tok, taps = self.aggregator(tok)
        tok = self.norm(tok)

        # ---- heads
        with torch.autocast(dev.type, enabled=False):          # intrinsics and poses in fp32
            intr, R_pred, t_pred = self.camera_head(tok[:, :, 0].float())
        fx, fy = torch.exp(intr[..., 0]) * W, torch.exp(intr[..., 1]) * H
        cx, cy = intr[..., 2] * W, intr[..., 3] * H
        K_pred = torch.zeros(b, v, 3, 3, device=dev)
        K_pred[..., 0, 0], K_pred[..., 1, 1], K_pred[..., 0, 2], K_pred[..., 1, 2] = fx, fy, cx, cy
        K_pred[..., 2, 2] = 1

        up = lambda z: F.interpolate(z, size=(H, W), mode="bilinear", align_corners=False)  # noqa: E731
        sw_logd = up(sweep_logd.flatten(0, 1)) if cost is not None else sweep_logd.flatten(0, 1)
        sw_conf = up(sweep_conf.flatten(0, 1)) if cost is not None else sweep_conf.flatten(0, 1)
        hd = has_depth.flatten()[:, None, None, None]
        sw = sweep_mask.flatten()[:, None, None, None]
        prior_log = torch.where(hd, logd_fill, torch.where(sw, sw_logd, torch.zeros_like(logd_fill)))
        prior_lvl = torch.where(hd, level, torch.ones_like(level))
        avail = (hd | sw).float().expand_as(prior_log)
        prior = torch.cat([prior_log, prior_lvl, avail], 1)
        taps_f = [t[:, :, 1:].flatten(0, 1) for t in taps]
        logd, conf_logit = self.dpt_head(taps_f, hp, wp, x.flatten(0, 1), prior, sw_conf)
        logd = logd.view(b, v, H, W)
        logd = logd + self.triangulated_shift(logd, sweep_logd, reliable, has_depth)
        depth_out = torch.exp(logd) * sv

        T_pred = torch.eye(4, device=dev).repeat(b, v, 1, 1)
        T_pred[..., :3, :3] = R_pred
        T_pred[..., :3, 3] = t_pred * s.view(b, 1, 1)
        return {
            "depth": depth_out,
            "log_depth": logd,
            "conf": 1 + torch.exp(conf_logit.view(b, v, H, W).clamp(max=10)),
            "K": K_pred,
            "cam_to_ref": T_pred,
            "rot": R_pred,
            "trans": t_pred,
            "intr": intr,
            "tokens": tok,
            "scale": s,
            "scale_mode": mode,
            "ref": ref,
        }
