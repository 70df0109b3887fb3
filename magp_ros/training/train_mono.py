"""magp_train_mono: train the monocular shape prior (`magp_ros.engine.mono`) on synthetic scenes.

    magp_train_mono --out out/mono --export magp_ros/weights/mono.safetensors

Each step's batch is fixed by the step number (scenes TRAIN_SEED0 + step * scenes_per_step + k,
both views of each, flipped and given sensor noise by the seed), so a resumed run sees what an uninterrupted one
would. Logs go to OUT/log.jsonl, a checkpoint to OUT/last.pt every --every steps (atomic);
--resume continues from it. The learning rate follows a cosine over --steps.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time

import numpy as np
import torch

from magp_ros.engine.mono import MonoConfig, MonoDepth, model_size, scale_free_loss
from magp_ros.training import seeds
from magp_ros.weights import save_checkpoint, save_state

TRAIN_SEED0 = seeds.MONO_TRAIN.start


class StepBatches(torch.utils.data.Dataset):
    """dataset[step] -> (images (B,3,H,W) in [0,1], log depth (B,H,W)) of that step's scenes."""

    def __init__(self, scenes, width, height):
        self.scenes, self.width, self.height = scenes, width, height

    def __len__(self):
        return 1 << 40

    def __getitem__(self, step):
        from magp_ros.training.synth import sample_views

        ims, logd = [], []
        for k in range(self.scenes):
            seed = TRAIN_SEED0 + step * self.scenes + k
            s = sample_views(seed, 2, self.width, self.height)
            flip = seed % 2 == 1
            rng = np.random.default_rng([seed, 1])
            # half the scenes with sensor noise (std up to 3 of 255), so the prior does not read
            # the renderer's clean texture as shape
            noise = rng.uniform(0, 3) if rng.random() < 0.5 else 0.0
            for v in range(2):
                im, d = s["rgb"][v], s["depth"][v]
                if noise:
                    im = np.clip(im + rng.normal(0, noise, im.shape), 0, 255).astype(np.uint8)
                if flip:
                    im, d = im[:, ::-1], d[:, ::-1]
                ims.append(np.ascontiguousarray(im))
                logd.append(np.log(np.ascontiguousarray(d)))
        x = torch.from_numpy(np.stack(ims)).permute(0, 3, 1, 2).float().div_(255.0)
        return x, torch.from_numpy(np.stack(logd))


def train(out_dir, steps, scenes_per_step, lr, cfg, export=None, resume=None, every=200, budget_min=None,
          stop_step=None):
    os.makedirs(out_dir, exist_ok=True)
    torch.manual_seed(0)
    net = MonoDepth(cfg)
    opt = torch.optim.AdamW(net.parameters(), lr, weight_decay=1e-4)
    start = 0
    if resume:
        ck = torch.load(resume, map_location="cpu", weights_only=True)
        net.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        start = int(ck["step"])
    w, h = model_size(cfg, 4 / 3)
    data = torch.utils.data.DataLoader(StepBatches(scenes_per_step, w, h), batch_size=None, num_workers=1,
                                       sampler=range(start, steps), prefetch_factor=4, persistent_workers=False)
    log = open(os.path.join(out_dir, "log.jsonl"), "a")
    t0 = time.time()
    net.train()
    run = None
    step = start
    for x, logd in data:
        for g in opt.param_groups:
            g["lr"] = lr * 0.5 * (1 + math.cos(math.pi * step / steps))
        loss = scale_free_loss(net(x), logd)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        run = loss.item() if run is None else 0.98 * run + 0.02 * loss.item()
        if step % 50 == 0 or step == steps:
            log.write(json.dumps({"step": step, "loss": round(run, 5), "lr": opt.param_groups[0]["lr"],
                                  "wall_s": round(time.time() - t0, 1)}) + "\n")
            log.flush()
        last = (step == steps or step == stop_step
                or (budget_min is not None and time.time() - t0 > 60 * budget_min))
        if step % every == 0 or last:
            save_checkpoint({"model": net.state_dict(), "opt": opt.state_dict(), "step": step, "cfg": net.cfg.to_dict()},
                            os.path.join(out_dir, "last.pt"))
            if export:
                save_state(net.eval(), export, {"steps": step, "of_steps": steps, "scenes_per_step": scenes_per_step,
                                               "lr": lr, "train_seed0": TRAIN_SEED0})
                net.train()
        if last:
            break
    log.close()
    return step


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/mono", help="run folder: log.jsonl, last.pt")
    ap.add_argument("--steps", type=int, default=3600, help="schedule length (cosine learning rate)")
    ap.add_argument("--scenes", type=int, default=8, help="scenes per step (2 views each)")
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--width", type=int, default=MonoConfig.width, help="input width the net runs at")
    ap.add_argument("--export", help="write safetensors weights here at every checkpoint")
    ap.add_argument("--resume", help="checkpoint to continue from (OUT/last.pt)")
    ap.add_argument("--every", type=int, default=200, help="checkpoint every this many steps")
    ap.add_argument("--budget-min", type=float, help="stop (with a checkpoint) after this many minutes")
    ap.add_argument("--stop-step", type=int, help="stop at this step (the schedule still spans --steps)")
    ap.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    a = ap.parse_args(argv)
    if a.resume and not os.path.isfile(a.resume):
        ap.error(f"--resume: no checkpoint at {a.resume}")
    if a.threads:
        torch.set_num_threads(a.threads)
    step = train(a.out, a.steps, a.scenes, a.lr, MonoConfig(width=a.width), a.export, a.resume, a.every, a.budget_min,
                 a.stop_step)
    print(f"stopped at step {step} of {a.steps}; checkpoint {os.path.join(a.out, 'last.pt')}")


if __name__ == "__main__":
    main()
