"""magp_train: train MAGP from scratch on synthetic metric scenes.

    magp_train --config magp_ros/weights/train_config.yaml --out out/magp --budget-min 60
    magp_train ... --resume out/magp/last.pt      # continue a run (weights, optimiser, step)
    magp_train ... --init magp_ros/weights/magp.safetensors   # start from shipped weights
    magp_train --config magp_ros/weights/train_gpu.yaml --device cuda ...   # on a GPU

The scenes are made on the CPU (`workers` processes); with `--device cuda` only the network
runs on the GPU, so a GPU run wants many CPU cores for data (`train_gpu.yaml`). Checkpoints
and exported weights are on the CPU either way, and a run resumes on either device.

Method pieces: Metric Scale Equivariant Augmentation (t, D and ground truth scaled by the same
alpha), Flexible Metric Conditioning (camera and depth dropped per view with p = 0.5, depth
sparsified by varied masks), loss L_rel + m_metric * L_metric with m_metric = (>= 2 views with
extrinsics or >= 1 view with depth).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field, asdict

import numpy as np
import torch
import torch.nn.functional as F

from magp_ros.engine.model import MAGP, MAGPConfig, SCALE_MU
from magp_ros.training import seeds
from magp_ros.weights import save_checkpoint, save_state


@dataclass
class TrainConfig:
    seed: int = 0
    steps: int = 200000
    batch: int = 8
    lr: float = 6e-4
    weight_decay: float = 0.02
    warmup: int = 300
    sizes: list = field(default_factory=lambda: [[128, 96]])   # (W, H) model input
    views: list = field(default_factory=lambda: [1, 2, 2, 2, 3, 4])   # sampled per batch
    p_drop_camera: float = 0.5
    p_drop_pose_only: float = 0.25     # of the views that keep their camera: intrinsics only
    p_drop_depth: float = 0.5
    # a posed view left without depth, when another view is posed, gets 'features' depth (what
    # the Reconstructor's rig triangulation hands the network at inference) with this probability
    p_rig_features: float = 0.0
    depth_modes: list = field(default_factory=lambda: ["realistic", "sparse", "scanlines", "dense"])
    msea_alpha: list = field(default_factory=lambda: [0.25, 4.0])  # log-uniform range
    w_metric: float = 1.0
    w_camera: float = 0.5
    w_conf: float = 0.05
    threads: int = 2
    workers: int = 1
    device: str = "cpu"            # torch device of the network: cpu, cuda, cuda:N
    log_every: int = 25
    ckpt_every: int = 200
    model: dict = field(default_factory=dict)
    zero_init: list = field(default_factory=list)   # parameter-name prefixes zeroed after --init


# --------------------------------------------------------------------------- data

def flexible_conditioning(sample, rng, cfg: TrainConfig):
    """Flexible Metric Conditioning on one synthetic sample (numpy, per view)."""
    from magp_ros.training.synth import simulate_depth_sensor

    v = sample["rgb"].shape[0]
    k_mask = rng.random(v) >= cfg.p_drop_camera
    pose_mask = k_mask & (rng.random(v) >= cfg.p_drop_pose_only)
    d_in = np.zeros_like(sample["depth"])
    for i in range(v):
        if rng.random() >= cfg.p_drop_depth:
            mode = cfg.depth_modes[rng.integers(len(cfg.depth_modes))]
            d = simulate_depth_sensor(sample["depth"][i], sample["rgb"][i], rng, mode,
                                      normal=sample["normal"][i], K=sample["K"][i])
            d_in[i] = np.nan_to_num(d, nan=0.0)
    posed = np.flatnonzero(pose_mask)
    for i in posed:
        if len(posed) >= 2 and not d_in[i].any() and rng.random() < cfg.p_rig_features:
            region = seen_by_others(sample, i, [j for j in posed if j != i])
            d = simulate_depth_sensor(sample["depth"][i], sample["rgb"][i], rng, "features", region=region)
            d_in[i] = np.nan_to_num(d, nan=0.0)
    return k_mask, pose_mask, d_in


def seen_by_others(sample, i, others, rel_tol=0.03):
    """bool (H,W): pixels of view i that one of the views `others` sees (gt depth agrees)."""
    from magp_ros.training.eval import covisible

    depth = sample["depth"].astype(np.float64)
    seen = np.zeros(depth[i].size, bool)
    for j in others:
        src, _ = covisible(depth, sample["K"], sample["cam_to_world"], i, j, rel_tol=rel_tol)
        seen[src] = True
    return seen.reshape(depth[i].shape) & (depth[i] > 0)


def make_batch(seed, cfg: TrainConfig):
    """One training batch (all samples share view count and size), as torch tensors."""
    from magp_ros.engine.rig.fill import depth_prior
    from magp_ros.training.synth import sample_views

    rng = np.random.default_rng(seed)
    v = int(cfg.views[rng.integers(len(cfg.views))])
    w, h = cfg.sizes[rng.integers(len(cfg.sizes))]
    cols = {k: [] for k in ("rgb", "depth", "K", "T", "km", "pm", "din", "prior", "dist")}
    for b in range(cfg.batch):
        s = None
        while s is None:
            try:
                s = sample_views(seeds.draw_train(rng), v, w, h)
            except Exception as e:  # a generator bug must not end a CPU-hours run
                print(f"synth sample failed, resampling: {e!r}", file=sys.stderr, flush=True)
        km, pm, din = flexible_conditioning(s, rng, cfg)
        alpha = math.exp(rng.uniform(*np.log(cfg.msea_alpha)))                 # MSEA
        T = s["cam_to_world"].copy()
        T[:, :3, 3] *= alpha
        cols["rgb"].append(s["rgb"])
        cols["depth"].append(s["depth"] * alpha)
        cols["K"].append(s["K"])
        cols["T"].append(T)
        cols["km"].append(km)
        cols["pm"].append(pm)
        cols["din"].append(din * alpha)
        priors = [depth_prior(d) for d in din * alpha]                        # what inference sees
        cols["prior"].append(np.stack([p if p is not None else np.zeros((h, w), np.float32) for p, _ in priors]))
        cols["dist"].append(np.stack([q if q is not None else np.zeros((h, w), np.float32) for _, q in priors]))
    t = {k: torch.from_numpy(np.stack(x)) for k, x in cols.items()}
    return {
        "images": t["rgb"].permute(0, 1, 4, 2, 3).float() / 255.0,
        "gt_depth": t["depth"].float(),
        "K": t["K"].float(),
        "cam_to_world": t["T"].float(),
        "k_mask": t["km"].bool(),
        "pose_mask": t["pm"].bool(),
        "depth": t["din"].float(),
        "depth_prior": t["prior"].float(),
        "prior_dist": t["dist"].float(),
    }


def _data_worker_init(_):
    import cv2
    cv2.setNumThreads(1)   # a scene per process: N processes, not N times OpenCV's pool


class BatchStream(torch.utils.data.IterableDataset):
    def __init__(self, cfg, start):
        self.cfg, self.start = cfg, start

    def __iter__(self):
        info = torch.utils.data.get_worker_info()
        wid, nw = (info.id, info.num_workers) if info else (0, 1)
        step = self.start + wid
        while True:
            yield make_batch(self.cfg.seed * 1_000_003 + step, self.cfg)
            step += nw


# --------------------------------------------------------------------------- loss

def has_metric_input(batch):
    """m_metric per sample: >= 2 views with extrinsics or >= 1 view with depth."""
    has_d = (batch["depth"] > 0).flatten(2).any(-1).any(-1)
    return (batch["pose_mask"].sum(1) >= 2) | has_d


def gt_relative(batch, out):
    """Ground-truth poses in the model's reference frame (metres)."""
    T = batch["cam_to_world"]
    b = T.shape[0]
    T_ref = T[torch.arange(b, device=T.device), out["ref"]]
    return torch.linalg.inv(T_ref)[:, None] @ T


def magp_loss(out, batch, cfg: TrainConfig):
    s = out["scale"].view(-1, 1, 1, 1)
    m_metric = has_metric_input(batch).float()                                  # (B,)
    gt_log = torch.log(batch["gt_depth"].clamp(min=1e-4) / s)
    err = out["log_depth"] - gt_log                                            # (B,V,H,W)
    shift = err.flatten(1).mean(1).view(-1, 1, 1, 1)
    l_rel_d = (err - shift).abs().flatten(1).mean(1)                           # scale-invariant
    l_met_d = err.abs().flatten(1).mean(1)
    # gradient term for sharp edges (scale-invariant)
    gx = (err[..., :, 1:] - err[..., :, :-1]).abs().flatten(1).mean(1)
    gy = (err[..., 1:, :] - err[..., :-1, :]).abs().flatten(1).mean(1)
    l_rel_d = l_rel_d + 0.5 * (gx + gy)

    # camera: rotation, translation (relative: best scale; metric: in units of s), intrinsics
    T_gt = gt_relative(batch, out)
    R_gt, t_gt = T_gt[..., :3, :3], T_gt[..., :3, 3] / out["scale"].view(-1, 1, 1)
    # chordal distance, not entrywise L1: L1's gradient pulls every entry toward its median,
    # which collapsed the head to the identity
    l_rot = (out["rot"] - R_gt).pow(2).sum((-1, -2)).add(1e-8).sqrt().mean(1)
    tp = out["trans"]
    k = ((tp * t_gt).sum((1, 2)) / (tp * tp).sum((1, 2)).clamp(min=1e-6)).detach().clamp(0.01, 100)
    l_rel_t = (tp * k.view(-1, 1, 1) - t_gt).abs().flatten(1).mean(1)
    l_met_t = (tp - t_gt).abs().flatten(1).mean(1)
    H, W = batch["gt_depth"].shape[-2:]
    Kg = batch["K"]
    intr_gt = torch.stack([torch.log(Kg[..., 0, 0] / W), torch.log(Kg[..., 1, 1] / H), Kg[..., 0, 2] / W, Kg[..., 1, 2] / H], -1)
    l_intr = (out["intr"] - intr_gt).abs().flatten(1).mean(1)

    # confidence: predict how right the depth is (target exp(-10 |err|), no gradient to depth)
    conf_t = torch.exp(-10 * err.detach().abs())
    l_conf = ((1 - 1 / out["conf"]) - conf_t).abs().flatten(1).mean(1)

    l_rel = l_rel_d + cfg.w_camera * (l_rot + l_rel_t + l_intr)
    l_metric = l_met_d + cfg.w_camera * l_met_t
    loss = (l_rel + m_metric * cfg.w_metric * l_metric + cfg.w_conf * l_conf).mean()
    stats = {
        "loss": loss.item(),
        "rel_depth": l_rel_d.mean().item(),
        "metric_depth": (l_met_d * m_metric).sum().item() / max(m_metric.sum().item(), 1),
        "rot": l_rot.mean().item(),
        "intr": l_intr.mean().item(),
    }
    return loss, stats


def forward(model, batch):
    return model(batch["images"], batch["K"], batch["k_mask"], batch["cam_to_world"], batch["pose_mask"], batch["depth"],
                 batch.get("depth_prior"), batch.get("prior_dist"))


# --------------------------------------------------------------------------- loop

def load_config(path):
    import yaml

    cfg = TrainConfig()
    if path:
        with open(path) as f:
            for k, val in (yaml.safe_load(f) or {}).items():
                if not hasattr(cfg, k):
                    raise ValueError(f"{path}: unknown training option {k!r}")
                setattr(cfg, k, val)
    return cfg


def _on_cpu(state):
    """A (nested) state dict with every tensor copied to the CPU: checkpoints load anywhere."""
    if isinstance(state, torch.Tensor):
        return state.detach().cpu()
    if isinstance(state, dict):
        return {k: _on_cpu(v) for k, v in state.items()}
    if isinstance(state, (list, tuple)):
        return type(state)(_on_cpu(v) for v in state)
    return state


def lr_at(cfg: TrainConfig, step, progress=None):
    """Linear warm-up, then a cosine to 0 over `progress` (default: step / cfg.steps)."""
    progress = step / cfg.steps if progress is None else progress
    return cfg.lr * min(1.0, (step + 1) / cfg.warmup) * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))


def train(cfg: TrainConfig, out_dir, budget_min=None, resume=None, init=None, export=None, stop_step=None,
          anneal_by_budget=False):
    """`anneal_by_budget`: the cosine ends at `budget_min` of this run's wall time or at
    cfg.steps, whichever comes first, so that a run on a time budget (a GPU lease) stops
    annealed, however many steps it managed."""
    os.makedirs(out_dir, exist_ok=True)
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    dev = torch.device(cfg.device)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {cfg.device!r}: this torch has no CUDA device "
                             f"(torch {torch.__version__}); use --device cpu")
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
    model = MAGP(MAGPConfig(**cfg.model))
    step, wall = 0, 0.0
    if init:
        from magp_ros.weights import load_state

        model.load_state_dict(load_state(init)[0])
        with torch.no_grad():   # e.g. a head whose input changed: start it from "no correction"
            for name, prm in model.named_parameters():
                if any(name.startswith(z) for z in cfg.zero_init):
                    prm.zero_()
    model.to(dev)
    # made after the move, so that its state lives on the device too
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    if resume:
        ck = torch.load(resume, map_location="cpu", weights_only=True)  # our own checkpoint; no pickle code
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])   # moves the state to the parameters' device
        step, wall = ck["step"], ck.get("wall", 0.0)
    print(f"params {sum(p.numel() for p in model.parameters()) / 1e6:.2f}M, start step {step}", flush=True)

    loader = torch.utils.data.DataLoader(BatchStream(cfg, step), batch_size=None, num_workers=cfg.workers,
                                         prefetch_factor=4 if cfg.workers else None, persistent_workers=False,
                                         pin_memory=dev.type == "cuda",
                                         worker_init_fn=_data_worker_init if cfg.workers else None)
    log = open(os.path.join(out_dir, "log.jsonl"), "a")
    t0 = time.time()
    wall0 = wall
    model.train()

    def checkpoint():
        ck = {"model": _on_cpu(model.state_dict()), "opt": _on_cpu(opt.state_dict()), "step": step,
              "wall": wall, "train_config": asdict(cfg)}
        save_checkpoint(ck, os.path.join(out_dir, "last.pt"))
        if export:
            save_state(model, export, {"steps": step, "wall_s": round(wall), "train_config": json.dumps(asdict(cfg))})

    for batch in loader:
        if dev.type != "cpu":
            batch = {k: x.to(dev, non_blocking=True) for k, x in batch.items()}
        progress = step / cfg.steps
        if anneal_by_budget and budget_min:
            progress = max(progress, (time.time() - t0) / (budget_min * 60))
        lr = lr_at(cfg, step, progress)
        for g in opt.param_groups:
            g["lr"] = lr
        out = forward(model, batch)
        loss, stats = magp_loss(out, batch, cfg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        step += 1
        wall = wall0 + time.time() - t0
        if step % cfg.log_every == 0:
            rec = {"step": step, "wall_s": round(wall, 1), "lr": lr, "views": int(batch["images"].shape[1]), **stats}
            print(json.dumps(rec), flush=True)
            log.write(json.dumps(rec) + "\n")
            log.flush()
        done = step >= cfg.steps or (stop_step is not None and step >= stop_step) or (budget_min is not None and time.time() - t0 > budget_min * 60)
        if step % cfg.ckpt_every == 0 or done:
            checkpoint()
        if done:
            break
    print(f"stopped at step {step}, {wall / 60:.1f} min of training in total", flush=True)
    return model


def main(argv=None):
    ap = argparse.ArgumentParser(prog="magp_train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", help="training YAML (TrainConfig fields)")
    ap.add_argument("--out", default="out/magp", help="run folder: log.jsonl, last.pt")
    ap.add_argument("--budget-min", type=float, help="stop after this many minutes of wall time")
    ap.add_argument("--steps", type=int, help="override total steps (cosine schedule length)")
    ap.add_argument("--stop-step", type=int, help="stop at this step (the schedule still spans --steps)")
    ap.add_argument("--resume", help="checkpoint to continue from (last.pt)")
    ap.add_argument("--init", help="safetensors weights to start from")
    ap.add_argument("--export", help="write safetensors weights here at every checkpoint")
    ap.add_argument("--device", help="torch device of the network (overrides the config's): cpu, cuda")
    ap.add_argument("--workers", type=int, help="data processes (overrides the config's)")
    ap.add_argument("--anneal-by-budget", action="store_true",
                    help="end the cosine learning-rate schedule at --budget-min (or --steps, if sooner)")
    a = ap.parse_args(argv)
    if a.resume and not os.path.isfile(a.resume):
        ap.error(f"--resume: no checkpoint at {a.resume}")
    cfg = load_config(a.config)
    if a.steps:
        cfg.steps = a.steps
    if a.device:
        cfg.device = a.device
    if a.workers is not None:
        cfg.workers = a.workers
    if a.anneal_by_budget and not a.budget_min:
        ap.error("--anneal-by-budget needs --budget-min")
    train(cfg, a.out, budget_min=a.budget_min, resume=a.resume, init=a.init, export=a.export, stop_step=a.stop_step,
          anneal_by_budget=a.anneal_by_budget)
    return 0


if __name__ == "__main__":
    sys.exit(main())
