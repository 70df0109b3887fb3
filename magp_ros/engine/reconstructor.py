"""Reconstructor: numpy in, numpy out. Resizing, metric bookkeeping and back-projection around
the MAGP network; no ROS.

    rec = Reconstructor()                              # shipped weights, CPU
    out = rec(images, K=None, cam_to_world=None, depth=None)

Given inputs are respected: returned intrinsics and extrinsics are the given ones, and where
valid depth was given the output depth is that depth (the depth prior fills the rest).
"""
from __future__ import annotations

import concurrent.futures
import os
import threading
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from magp_ros.engine.composition import monocular_away_from_samples, prior_at_sample_scale
from magp_ros.engine.confidence import composed_confidence, filled_confidence, unreliable_confidence
from magp_ros.engine.geometry import (backproject, depth_to_model, in_unit, metric_unit, scale_intrinsics,
                                      upsample_at)
from magp_ros.engine.inputs import check_finite, check_inputs
from magp_ros.engine.model import MAGP, MAGPConfig
from magp_ros.engine.plan import Plan, Reconstruction, ScaleEvidence
from magp_ros.engine.rig.depth import rig_depth
from magp_ros.engine.rig.fill import depth_prior
from magp_ros.engine.tuning import TUNING

DEFAULT_RESOLUTION = 192  # model input width; height follows the aspect ratio
_POOL_LOCK = threading.Lock()


def limit_threads(n):
    """Give torch and every BLAS loaded in the process (numpy's, scipy's and OpenCV's OpenBLAS)
    the same n threads. A BLAS team on every core stalls whenever another process holds one:
    with one of 2 cores busy, the feature matcher of a 2-RGB-camera call at 640x480 took 540 ms
    with OpenBLAS on both cores and 30 ms on one."""
    import cv2  # noqa: F401  (each loads its own OpenBLAS: load them before limiting)
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(n)
    threadpool_limits(limits=n, user_api="blas")


def cpu_has_bf16():
    """True on CPUs with native bf16 matrix instructions (AVX512-BF16 or AMX), where bf16 autocast
    is faster; on others it is emulated and slower."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith("flags")), "").split()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


class Reconstructor:
    """MAGP inference on numpy arrays. `weights`: path, None (shipped) or 'random' (untrained,
    for development only). `triangulate`: give views that have a camera but no depth the
    depth triangulated from the rig (`rig_depth`), and views posed by matching the depth
    triangulated with those poses (a second network pass; from images alone, scaled to the
    first pass's depth, the network's guess of a scale images cannot give); False leaves them
    to the network alone.
    `relpose`: give views without extrinsics the pose found from matched features
    (`magp_ros.engine.rig.relpose`) where it is well supported; False keeps the camera head's.
    `mono`: the monocular shape prior (`magp_ros.engine.mono`) for views without depth: far from
    sparse samples, averaged in near them, and whole where there are none; a weights path,
    None (shipped, if present) or False (the network's depth there).
    `bf16`: autocast the network to bfloat16 (None: where the CPU has native bf16; the plane
    sweep and all geometry stay float32; magp_eval's figures are the same to 4 digits).
    `num_threads`: torch's and the BLAS libraries' threads (`limit_threads`; for the whole
    process); None leaves both as they are."""

    def __init__(self, weights=None, device="cpu", resolution=None, num_threads=None, bf16=None,
                 triangulate=True, relpose=True, mono=None):
        if num_threads:
            limit_threads(int(num_threads))
        self.device = torch.device(device)
        if weights == "random":
            cfg, meta, state = MAGPConfig(), {}, None
        else:
            from magp_ros.weights import load_state

            state, cfg_d, meta = load_state(weights)
            cfg = MAGPConfig(**cfg_d)
        self.model = MAGP(cfg)
        if state is not None:
            self.model.load_state_dict(state)
        self.model.eval().to(self.device)
        self.meta = meta
        self.cfg = cfg
        self.resolution = int(resolution or meta.get("resolution", DEFAULT_RESOLUTION))
        self.bf16 = bool(bf16) if bf16 is not None else (self.device.type == "cpu" and cpu_has_bf16())
        if self.bf16:
            self._cast_weights_bf16()
        # the DPT head's convolutions take NHWC maps (see DPTHead.forward); NHWC weights keep
        # mkldnn from reordering both: 2 views at the default size, forward 38 -> 30 ms in fp32,
        # 31 -> 28 ms in bf16 (2 threads)
        self.model.dpt_head.to(memory_format=torch.channels_last)
        self._pool, self._pool_pid = None, None
        self.tuning = TUNING            # the values the Reconstructor's own stages read
        self.triangulate = bool(triangulate)
        self.relpose = bool(relpose)
        if mono is False:
            self.mono = None
        else:
            from magp_ros.engine.mono import load_mono

            self.mono = load_mono(mono)
        w, h = self.model_size(4 / 3)
        self.input_size = (w, h)
        self.token_dim = cfg.dim + 4          # learned features + (x, y, z, depth) in metres
        self.tokens_per_view = 1 + (w // cfg.patch) * (h // cfg.patch)

    def _prior_pool(self):
        """One helper thread, made in the process that uses it (a pool inherited through fork
        has no thread and would never run the work)."""
        with _POOL_LOCK:     # (calls may come from several threads: magp_node's sets_in_flight)
            if self._pool_pid != os.getpid():
                self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="magp_prior")
                self._pool_pid = os.getpid()
            return self._pool

    def _cast_weights_bf16(self):
        """Store the Linear and Conv2d weights that run under bf16 autocast in bf16, so autocast
        does not cast them again on every call (~200 copies a forward); the layers kept in fp32
        (camera head, the DPT head's output layer) stay fp32. Same values, same outputs."""
        keep = {id(m) for m in self.model.camera_head.modules()} | {id(self.model.dpt_head.out[-1])}
        for m in self.model.modules():
            if isinstance(m, (torch.nn.Linear, torch.nn.Conv2d)) and id(m) not in keep:
                m.to(torch.bfloat16)

    def model_size(self, aspect):
        """(W, H) the network runs at for an image of width/height `aspect`."""
        p = self.cfg.patch
        w = max(p, int(round(self.resolution / p)) * p)
        h = max(p, int(round(self.resolution / aspect / p)) * p)
        return w, h

    # ------------------------------------------------------------------ inference
    def plan(self, K, cam_to_world, depth, points=True):
        """The Plan the Reconstructor runs for these inputs (per view, None where not given)."""
        return Plan.from_inputs(K, cam_to_world, depth, triangulate=self.triangulate,
                                relpose=self.relpose, mono=self.mono is not None, points=points)

    @torch.inference_mode()
    def __call__(self, images, K=None, cam_to_world=None, depth=None, points=True):
        """See the module docstring; `points=False` skips the full-resolution point maps
        (`points` is then None) for callers that back-project a subsample themselves.
        Returns a `Reconstruction`; raises `InputError` (a ValueError) naming the view at fault."""
        images, K_in, T_given, D_given, size = check_inputs(images, K, cam_to_world, depth)
        plan = self.plan(K_in, T_given, D_given, points)
        st = _Work(images=images, K_in=K_in, T_given=T_given, D_given=D_given, size=size, plan=plan)
        self._start_shape_prior(st)
        for stage in plan.stages:
            getattr(self, "_stage_" + stage)(st)
        return check_finite(st.result)

    def _start_shape_prior(self, st):
        # The shape prior reads the images alone, so it can run on the helper thread while the
        # rig's depth is found, when the network leaves a core free (as for the full-resolution
        # priors). Started for the views it will most likely serve: those without depth outside
        # a stereo pair (a pair's views get dense depth from matching); `_stage_shape_prior`
        # computes any others.
        if "shape_prior" not in st.plan.stages or torch.get_num_threads() >= (os.cpu_count() or 1):
            return
        from magp_ros.engine.rig.stereo import paired_views

        paired = paired_views(st.T_given, range(st.v))
        views = [i for i in range(st.v) if st.D_given[i] is None and i not in paired]
        if views:
            st.early_shape = (views, self._prior_pool().submit(self._relative_depth, [st.images[i] for i in views]))

    def _relative_depth(self, images):
        from magp_ros.engine.mono import relative_depth

        with torch.inference_mode():        # (thread-local: the helper thread's own)
            return relative_depth(self.mono, images)

    def _stage_metric_unit(self, st):
        # everything below runs in a unit measured from the metric inputs, with translations
        # rounded to a fine grid of it: scaling the given translations and depths by any alpha
        # then gives the same numbers to work on, so every threshold (feature checks, the plane
        # sweep, bf16 rounding) decides the same way and f(I, K, R, a t, a D) = a f(I, K, R, t, D)
        # holds to float precision, not only approximately
        st.unit = metric_unit(st.T_given, st.D_given)
        st.T_in = [None if t is None else in_unit(t, st.unit) for t in st.T_given]
        # (depth: float64 division, then float32; the caller's own float32 rounding of a scaled
        # depth is below what any grid could undo)
        st.D_in = [None if d is None else (d.astype(np.float64) / st.unit).astype(np.float32) for d in st.D_given]

    def _stage_rig_depth(self, st):
        st.rig_points = rig_depth(st.images, st.K_in, st.T_in, st.D_in, cache=st.tri_cache)
        st.D_in = [st.rig_points[i][0] if i in st.rig_points else d for i, d in enumerate(st.D_in)]
        st.ran.append("rig_depth")

    def _stage_network(self, st):
        st.net = self._infer(st.images, st.K_in, st.T_in, st.D_in, st.size, st.prior_cache, st.depth_views)
        st.first = st.net
        st.K_out, st.T_out, st.ref = st.net["K"], st.net["cam_to_world"], st.net["ref"]
        # the views without depth whose samples are sparse or absent (the shape prior's)
        st.sparse = [i for i in range(st.v) if st.D_given[i] is None and not st.dense_samples(i)]
        st.ran.append("network")

    def _stage_shape_prior(self, st):
        st.shape = self._monocular_shape(st.images, st.net["depth"], st.sparse, st.early_shape)
        st.ran.append("shape_prior")

    def _stage_match_poses(self, st):
        st.matched = self._poses_from_matches(st.images, st.K_in, st.T_in, st.D_in, st.K_out, st.T_out, st.ref)
        st.ran.append("match_poses")

    def _stage_second_pass(self, st):
        # views posed by matching can be triangulated like a given rig (in the unit of the
        # matched translations): their depth from those poses, then the network once more
        # with it; poses and intrinsics stay the ones the depth was triangulated with
        # (views with rig points have depth now: only the newly posed ones are triangulated)
        if not st.matched:
            return
        extra = rig_depth(st.images, list(st.K_out), list(st.T_out), st.D_in, cache=st.tri_cache)
        if not extra:
            return
        st.rig_points.update(extra)
        st.D_in = [extra[i][0] if i in extra else d for i, d in enumerate(st.D_in)]
        st.net = self._infer(st.images, st.K_in, st.T_in, st.D_in, st.size, st.prior_cache, st.depth_views)
        # the evidence the inputs carried, not the pass's
        st.net["K"], st.net["cam_to_world"], st.net["scale_mode"] = st.K_out, st.T_out, st.first["scale_mode"]
        st.second_pass = True
        st.ran.append("second_pass")

    def _stage_compose(self, st):
        # Sparse samples (wide baselines: not a stereo pair's dense matching) pin the network
        # only near them; farther out it extrapolates the nearest ones, and the shape prior,
        # at the samples' scale, is better. Views without samples take the prior's
        # shape whole, at the network's median depth. Without a prior, from images alone, the
        # first pass's shape stands in. From images alone the samples rest on matched poses, a
        # few degrees off: there the prior keeps its shape whole at their median scale.
        h0, w0 = st.size
        shape = st.shape
        whole_at_sample_scale = st.images_alone_twice and bool(shape)
        if not shape and st.images_alone_twice:
            shape = st.shape = {i: st.first["depth"][i] for i in st.sparse if i in st.rig_points}
        for i, mono in shape.items():
            samples = np.isfinite(st.rig_points[i][0]) if i in st.rig_points else np.zeros((h0, w0), bool)
            if i not in st.rig_points:
                st.net["depth"][i] = mono
            elif st.dense_samples(i):
                continue
            elif whole_at_sample_scale:
                st.net["depth"][i] = prior_at_sample_scale(mono, st.net["depth"][i], samples)
                samples = np.zeros_like(samples)        # its confidence: the prior's shape whole
            else:
                st.net["depth"][i] = monocular_away_from_samples(mono, st.net["depth"][i], samples,
                                                                 st.sample_distance(i))
            st.net["conf"][i] = composed_confidence(samples, st.sample_distance(i) if samples.any() else None)
        st.ran.append("compose")

    def _stage_images_only_scale(self, st):
        # a second pass from images alone: the matched translations' length is the camera
        # head's guess; the network's depth is the better-founded guess of the scale (as one
        # pass would give it)
        if not st.images_alone_twice:
            return
        guess = np.stack([st.shape[i] if i in st.shape else st.first["depth"][i] for i in range(st.v)])
        k = float(np.median(guess) / np.median(st.net["depth"]))
        st.net["depth"] = st.net["depth"] * np.float32(k)
        T_out, ref = st.T_out, st.ref
        rel = np.linalg.inv(T_out[ref]) @ T_out            # about the reference view
        rel[:, :3, 3] *= k
        st.T_out = T_out[ref] @ rel
        st.ran.append("images_only_scale")

    def _stage_metres(self, st):
        # back to metres; given inputs come back exactly as given
        st.depth_out = st.net["depth"] * np.float32(st.unit)
        st.T_out = st.T_out.copy()
        st.T_out[:, :3, 3] *= st.unit
        for i in range(st.v):
            if st.T_given[i] is not None:
                st.T_out[i] = st.T_given[i]
            if st.D_given[i] is not None:
                valid = np.isfinite(st.D_given[i])
                np.copyto(st.depth_out[i], st.D_given[i], where=valid)
                st.net["conf"][i] = filled_confidence(st.net["conf"][i], valid)
        st.ran.append("metres")

    def _stage_scale_evidence(self, st):
        # Per view: does its metric scale rest on enough evidence? Given depth is metric; a
        # posed view without depth has the rig's samples, enough of them reaching over enough
        # of the image (beyond their reach the scale is extrapolated); anything else has no
        # metric evidence of its own.
        st.evidence = []
        for i in range(st.v):
            if st.D_given[i] is not None:
                st.evidence.append(ScaleEvidence("depth", int(np.isfinite(st.D_given[i]).sum()), 1.0))
                continue
            if not st.metric_scene or i not in st.rig_points:
                st.evidence.append(ScaleEvidence("none", 0, 0.0))
                continue
            st.evidence.append(ScaleEvidence.of_samples(st.rig_points[i][0], self.tuning.samples_reach[1],
                                                        st.sample_distance(i)))
        st.reliable = np.array([e.supports_scale(self.tuning) for e in st.evidence])
        for i in np.flatnonzero(~st.reliable):
            st.net["conf"][i] = unreliable_confidence(st.net["conf"][i])
        st.ran.append("scale_evidence")

    def _stage_points(self, st):
        st.points = np.stack([backproject(st.depth_out[i], st.K_out[i], st.T_out[i])
                              for i in range(st.v)]).astype(np.float32, copy=False)
        st.ran.append("points")

    def _stage_tokens(self, st):
        tokens = self._geometry_tokens(st.net["tokens"], st.depth_out, st.K_out, st.T_out)
        st.ran.append("tokens")
        st.result = Reconstruction(
            depth=st.depth_out, confidence=st.net["conf"], K=st.K_out, cam_to_world=st.T_out,
            points=st.points, tokens=tokens, scale=st.net["scale"] * st.unit,
            scale_mode=st.net["scale_mode"],
            rig_points={i: int(n) for i, (_, n) in st.rig_points.items()},
            pose_matches=st.matched, given=st.given, scale_reliable=st.reliable,
            scale_evidence=tuple(st.evidence), plan=st.plan, stages=tuple(st.ran))

    def _infer(self, images, K_in, T_in, D_in, size, prior_cache=None, as_filled=()):
        """One network pass at the model's resolution, brought back to the input resolution:
        depth, confidence, K and cam_to_world (given ones kept), tokens, scale; lengths in the
        unit T_in and D_in are in. prior_cache: a dict kept between the passes of one call.
        as_filled: views whose depth is their depth input completed by the fill, without the
        network's correction (given depth: doc/ablation.md)."""
        h0, w0 = size
        v = len(images)
        w, h = self.model_size(w0 / h0)
        sx, sy = w / w0, h / h0
        import cv2

        ims = np.stack([cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) if (w, h) != (w0, h0) else im for im in images])
        Km = np.stack([scale_intrinsics(k, sx, sy) if k is not None else np.eye(3) for k in K_in])
        Tm = np.stack([t if t is not None else np.eye(4) for t in T_in])
        Dm = np.zeros((v, h, w), np.float32)
        Pm = np.zeros((v, h, w), np.float32)
        Qm = np.zeros((v, h, w), np.float32)
        full = []
        # a view's depth that is the same array as in an earlier pass of this call (the second
        # pass) has the same priors: found once (prior_cache: view -> (depth, model-resolution
        # depth, prior, distance, full-resolution prior or None))
        cache = {} if prior_cache is None else prior_cache
        for i, d in enumerate(D_in):
            if d is not None:
                hit = cache.get(i)
                if hit is None or hit[0] is not d:
                    dm = depth_to_model(d, w, h)
                    hit = cache[i] = [d, dm, *depth_prior(dm), None]
                Dm[i] = hit[1]
                # the network sees the prior completed at its own resolution, as in training;
                # the output is built on the prior completed at the input resolution, from
                # every measurement
                pm, qm = hit[2], hit[3]
                if pm is not None:
                    Pm[i], Qm[i] = pm, qm
                    full.append(i)
        # the full-resolution priors are not needed before the network's output: filled on a
        # helper thread while it runs (OpenCV and numpy release the GIL) when the network leaves
        # a core free. With one model thread, as magp_node runs it, a 2-view 640x480 RGB-D call
        # takes 50 ms instead of 57; with a thread on every core the helper only stalls the
        # network's OpenMP team (46 -> 53 ms), so then they are filled after it
        # A view given depth returns this prior: its colours decide the side of a depth edge.
        # The rig's samples keep the prior the network was trained to correct.
        def fill_full():
            for i in full:
                if cache[i][4] is None:
                    cache[i][4] = depth_prior(D_in[i], images[i] if i in as_filled else None)[0]
            return {i: cache[i][4] for i in full}
        pending = None
        if full and torch.get_num_threads() < (os.cpu_count() or 1):
            pending = self._prior_pool().submit(fill_full)
        k_mask = np.array([k is not None for k in K_in])
        p_mask = np.array([t is not None for t in T_in])

        dev = self.device
        tens = lambda a, dt=torch.float32: torch.from_numpy(np.ascontiguousarray(a)).to(dev, dt)[None]  # noqa: E731
        # poses go in relative to the first posed view, in float64, so a world frame far from
        # the origin costs no float32 precision
        ref = int(np.argmax(p_mask)) if p_mask.any() else 0
        T_ref = Tm[ref] if p_mask.any() else np.eye(4)
        Tm_rel = np.linalg.inv(T_ref) @ Tm
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16 and dev.type == "cpu"):
            out = self.model(tens(ims).permute(0, 1, 4, 2, 3) / 255.0, tens(Km), tens(k_mask, torch.bool),
                             tens(Tm_rel), tens(p_mask, torch.bool), tens(Dm), tens(Pm), tens(Qm))

        # ---- back to the input resolution
        logd = out["log_depth"].float()[0]                                     # (V,h,w) units of s
        s = float(out["scale"][0])
        # where the rig gave depth, the network's correction to the prior is upsampled and
        # applied to the full-resolution prior, so the output keeps the detail of every
        # measurement; views given depth keep the prior (`as_filled`), views whose depth is
        # valid everywhere are that depth: nothing to compute
        priors = pending.result() if pending is not None else fill_full()
        priors = [priors.get(i) for i in range(v)]
        holes = [None if d is None else ~np.isfinite(d) for d in D_in]
        n_holes = [None if m is None else int(np.count_nonzero(m)) for m in holes]
        dense = [n == 0 for n in n_holes]
        # views of the rig with a few holes (depth carried from a depth camera) get the
        # correction at their holes only: the rest of the view is that depth
        filled = [i in as_filled and priors[i] is not None for i in range(v)]
        few = [priors[i] is not None and not filled[i] and 0 < n_holes[i] <= self.tuning.holes_at_pixels * h0 * w0
               for i in range(v)]
        rest = [i for i in range(v) if not (dense[i] or few[i] or filled[i])]
        depth_out = np.empty((v, h0, w0), np.float32)
        for i in range(v):
            if dense[i] or few[i]:
                depth_out[i] = D_in[i]
            elif filled[i]:
                depth_out[i] = priors[i]
            if few[i]:
                idx = np.flatnonzero(holes[i])          # (2x faster than a 2-D nonzero)
                ys, xs = np.divmod(idx, w0)
                corr = (logd[i] - torch.log(torch.from_numpy(Pm[i]).clamp(min=1e-6) / s)).cpu().numpy()
                p = np.maximum(priors[i].reshape(-1)[idx], np.float32(1e-6 * s))
                depth_out[i].reshape(-1)[idx] = p * np.exp(upsample_at(corr, ys, xs, h0, w0))
        if rest:
            lg = logd[rest]
            for k, i in enumerate(rest):
                if priors[i] is not None:
                    lg[k] = lg[k] - torch.log(torch.from_numpy(Pm[i]).clamp(min=1e-6) / s)
            lg = F.interpolate(lg[:, None], size=(h0, w0), mode="bilinear", align_corners=False)[:, 0]
            for k, i in enumerate(rest):
                if priors[i] is not None:
                    lg[k] = lg[k] + torch.log(torch.from_numpy(priors[i]).clamp(min=1e-6) / s)
            depth_out[rest] = (torch.exp(lg) * s).cpu().numpy()
        conf = F.interpolate(out["conf"].float()[0][:, None], size=(h0, w0), mode="bilinear", align_corners=False)[:, 0]
        conf = conf.cpu().numpy().astype(np.float32)
        for i in rest:
            if D_in[i] is not None:
                np.copyto(depth_out[i], D_in[i], where=~holes[i])

        K_pred = out["K"].float()[0].cpu().numpy().astype(np.float64)
        K_out = np.stack([K_in[i] if K_in[i] is not None else scale_intrinsics(K_pred[i], 1 / sx, 1 / sy) for i in range(v)])
        T_pred = out["cam_to_ref"].float()[0].cpu().numpy().astype(np.float64)
        T_pred[ref] = np.eye(4)     # the reference view defines the frame
        T_out = np.stack([T_in[i] if T_in[i] is not None else T_ref @ T_pred[i] for i in range(v)])
        return {"depth": depth_out, "conf": conf, "K": K_out, "cam_to_world": T_out, "ref": ref,
                "tokens": out["tokens"].float()[0].cpu().numpy(), "scale": s, "scale_mode": int(out["scale_mode"][0])}

    def _monocular_shape(self, images, depth, views, early=None):
        """{view: depth (H,W)} for `views`: the shape prior's (`magp_ros.engine.mono`) at the median
        of the network's depth `depth` (V,H,W), its guess of the unit; {} without a shape prior.
        early: (views, future of their relative depths) started before, or None."""
        if self.mono is None or not views:
            return {}
        got = {}
        if early is not None:
            ready = early[1].result()
            got = {i: ready[k] for k, i in enumerate(early[0])}
        rest = [i for i in views if i not in got]
        if rest:
            got.update(zip(rest, self._relative_depth([images[i] for i in rest])))
        return {i: got[i] * np.float32(np.median(depth[i])) for i in views}

    @staticmethod
    def _poses_from_matches(images, K_in, T_in, D, K_out, T_out, ref):
        """Views without extrinsics get their pose from matched features (`magp_ros.engine.rig.relpose`)
        against each posed view, where enough matches support it: of the supported estimates,
        a metric one (the posed view or this one has depth) before one known only in
        direction, then the one with the most matches. The camera head's prediction stays
        otherwise. A translation known only in direction takes its length from the depth
        either view has (`relpose.translation_length`), else keeps the network's. Views without K
        take the focal length the estimate found. Updates K_out and T_out in place; returns
        {view: supporting matches}."""
        import cv2

        from magp_ros.engine.rig import relpose

        done = {}
        feats = {}
        anchors = [ref] + [j for j in range(len(images)) if j != ref and T_in[j] is not None]
        for i in range(len(images)):
            if i == ref or T_in[i] is not None:
                continue
            best = None
            for j in anchors:
                for k in (j, i):
                    if k not in feats:
                        feats[k] = relpose.features(images[k])
                try:
                    r = relpose.relative_pose(images[j], images[i], D[j], D[i], K_in[j], K_in[i],
                                              feats=(feats[j], feats[i]))
                except (cv2.error, np.linalg.LinAlgError, ValueError):
                    r = None     # an estimator failed on degenerate matches
                if r is not None and r["reliable"]:
                    # a translation known in direction only: its length from depth either view has
                    k = None if r["metric"] else relpose.translation_length(r, D[j], D[i])
                    key = (r["metric"] or k is not None, r["n_inl"])
                    if best is None or key > best[0]:
                        best = (key, j, r, k)
            if best is None:
                continue
            _, j, r, k = best
            t = r["t"]
            if not r["metric"]:
                # exactly metric where depth gave the length, else the network's
                t = t * (k if k is not None else np.linalg.norm((np.linalg.inv(T_out[j]) @ T_out[i])[:3, 3]))
            T_rel = np.eye(4)
            T_rel[:3, :3], T_rel[:3, 3] = r["R"], t
            T_out[i] = T_out[j] @ T_rel
            if K_in[i] is None:
                K_out[i] = r["K1"]
            if j == ref and K_in[ref] is None and not done:
                K_out[ref] = r["K0"]
            done[i] = r["n_inl"]
        return done

    def _geometry_tokens(self, feats, depth, K, T):
        """Geometry tokens (V, T, C+4): the network's final tokens followed by each token's
        metric anchor in the world frame: (x, y, z, depth) in metres of its patch centre (camera
        token: camera centre, depth 0). The network works in a normalised unit; the anchor is
        what makes the tokens metric for a policy."""
        v, t, c = feats.shape
        p = self.cfg.patch
        h0, w0 = depth.shape[1:]
        w, h = self.model_size(w0 / h0)
        hp, wp = h // p, w // p
        # patch centres at the input resolution
        uc = ((np.arange(wp) + 0.5) * p) * (w0 / w) - 0.5
        vc = ((np.arange(hp) + 0.5) * p) * (h0 / h) - 0.5
        ui = np.clip(np.round(uc).astype(int), 0, w0 - 1)
        vi = np.clip(np.round(vc).astype(int), 0, h0 - 1)
        out = np.zeros((v, t, c + 4), np.float32)
        out[..., :c] = feats
        for i in range(v):
            d = depth[i][np.ix_(vi, ui)]                                        # (hp,wp)
            x = (ui[None, :] - K[i, 0, 2]) / K[i, 0, 0] * d
            y = (vi[:, None] - K[i, 1, 2]) / K[i, 1, 1] * d
            pc = np.stack([x, y, d], -1).reshape(-1, 3)
            pw = pc @ T[i][:3, :3].T + T[i][:3, 3]
            out[i, 0, c:c + 3] = T[i][:3, 3]
            out[i, 1:, c:c + 3] = pw
            out[i, 1:, c + 3] = d.reshape(-1)
        return out


@dataclass
class _Work:
    """What the stages of one call read and write (in the metric unit until `metres`)."""
    images: list
    K_in: list
    T_given: list
    D_given: list
    size: tuple
    plan: Plan
    unit: float = 1.0
    T_in: list = None
    D_in: list = None
    rig_points: dict = field(default_factory=dict)   # view -> (depth (H,W), sample count)
    tri_cache: dict = field(default_factory=dict)    # features and greys, shared by both rig passes
    prior_cache: dict = field(default_factory=dict)  # depth priors, shared by both network passes
    net: dict = None
    first: dict = None
    K_out: np.ndarray = None
    T_out: np.ndarray = None
    ref: int = 0
    sparse: list = field(default_factory=list)
    shape: dict = field(default_factory=dict)
    early_shape: tuple = None                        # (views, future): the shape prior started early
    matched: dict = field(default_factory=dict)
    second_pass: bool = False
    depth_out: np.ndarray = None
    points: np.ndarray = None
    evidence: list = field(default_factory=list)
    reliable: np.ndarray = None
    result: Reconstruction = None
    ran: list = field(default_factory=lambda: ["metric_unit"])

    _sample_dist: dict = field(default_factory=dict)

    @property
    def v(self):
        return len(self.images)

    def sample_distance(self, i):
        """Distance (H,W) of each pixel of view i to its nearest rig sample, found once a call
        (the rig points do not change after the passes that make them)."""
        if i not in self._sample_dist:
            from magp_ros.engine.confidence import sample_distance

            self._sample_dist[i] = sample_distance(np.isfinite(self.rig_points[i][0]))
        return self._sample_dist[i]

    @property
    def given(self):
        return {"K": np.array([k is not None for k in self.K_in]),
                "pose": np.array([t is not None for t in self.T_given]),
                "depth": np.array([d is not None for d in self.D_given])}

    def dense_samples(self, i):
        """View i's rig samples are dense (a stereo pair's or a depth view's carried in)."""
        h0, w0 = self.size
        return i in self.rig_points and self.rig_points[i][1] >= TUNING.fill_sparse_fraction * h0 * w0

    @property
    def depth_views(self):
        """Views given depth."""
        return {i for i, d in enumerate(self.D_given) if d is not None}

    @property
    def metric_scene(self):
        """Some given input carries metres: a depth view, or two posed views (a baseline)."""
        given = self.given
        return bool(given["depth"].any() or given["pose"].sum() >= 2)

    @property
    def images_alone_twice(self):
        """A second pass ran on poses matched from images alone (no metric input)."""
        return self.second_pass and not self.metric_scene
