"""What the Reconstructor does with the inputs it is given: the case and the stages it runs, and
the result it returns.

    plan = Plan.from_inputs(K, cam_to_world, depth, triangulate=True, relpose=True, mono=True)
    plan.case      # Case.POSED_RGB
    plan.stages    # ('metric_unit', 'rig_depth', 'network', 'shape_prior', 'compose', ...)

The case follows from which inputs are given (per view: K, pose, depth); the stages follow
from the case and the Reconstructor's options. A stage marked conditional in STAGES runs only
when the stage before it found something (`Reconstruction.stages` lists what ran).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from enum import Enum

import numpy as np


class Case(str, Enum):
    RGBD = "RGB-D"                          # every view has depth
    POSED_STEREO = "posed stereo pair"      # every view posed, views without depth include a side-by-side pair
    POSED_RGB = "posed wide-baseline RGB"   # every view posed, no stereo pair among those without depth
    PARTLY_POSED = "partly posed"           # some views posed or with depth, others not
    IMAGES_ONLY = "images only"             # no pose and no depth (intrinsics may be given)


# stage -> what it does (the Reconstructor has a method _stage_<name> for each)
STAGES = {
    "metric_unit": "the scene's unit of length from the given metric inputs (exact scale equivariance)",
    "rig_depth": "depth for posed views without depth: carried from depth views, triangulated, grown, stereo-matched",
    "network": "one MAGP pass at the model's resolution, back to the input resolution",
    "shape_prior": "the monocular shape prior's depth for views with sparse or no depth samples",
    "match_poses": "poses of unposed views from matched features against posed ones",
    "second_pass": "(conditional: poses were matched) rig depth from the matched poses, the network again",
    "compose": "sparse samples composed with the shape prior; views without samples take its shape",
    "images_only_scale": "(conditional: a second pass from images alone) the network's scale kept",
    "metres": "back to metres; given intrinsics, extrinsics and depth restored as given",
    "scale_evidence": "per view, whether its metric scale rests on enough consistent evidence",
    "points": "world points of every pixel",
    "tokens": "geometry tokens with their metric anchors",
}


@dataclass(frozen=True)
class Plan:
    case: Case
    stages: tuple

    @classmethod
    def from_inputs(cls, K, cam_to_world, depth, *, triangulate=True, relpose=True, mono=True,
                    points=True):
        """K, cam_to_world, depth: per view, None where not given."""
        from magp_ros.engine.rig.stereo import paired_views

        v = len(K)
        posed = [i for i in range(v) if cam_to_world[i] is not None]
        no_depth = [i for i in range(v) if depth[i] is None]
        if not no_depth:
            case = Case.RGBD
        elif len(posed) == v:
            rgb = [i for i in no_depth if K[i] is not None]
            case = Case.POSED_STEREO if paired_views(cam_to_world, rgb) else Case.POSED_RGB
        elif posed or len(no_depth) < v:
            case = Case.PARTLY_POSED
        else:
            case = Case.IMAGES_ONLY
        with_K_pose = [i for i in posed if K[i] is not None]
        ref = posed[0] if posed else 0
        unposed = [i for i in range(v) if cam_to_world[i] is None and i != ref]
        stages = ["metric_unit"]
        if triangulate and len(with_K_pose) >= 2 and any(depth[i] is None for i in with_K_pose):
            stages.append("rig_depth")
        stages.append("network")
        if mono and no_depth:
            stages.append("shape_prior")
        if relpose and unposed:
            stages.append("match_poses")
            if triangulate:
                stages.append("second_pass")
        if no_depth and ("shape_prior" in stages or "second_pass" in stages):
            stages.append("compose")
        if "second_pass" in stages and len(posed) < 2 and len(no_depth) == v:
            stages.append("images_only_scale")
        stages += ["metres", "scale_evidence"]
        if points:
            stages.append("points")
        stages.append("tokens")
        return cls(case, tuple(stages))


@dataclass(frozen=True)
class ScaleEvidence:
    """What a view's metric scale rests on. source: "depth" (given), "samples" (the rig's
    triangulated or stereo samples) or "none"; samples: how many pixels carry it; reach: the
    share of the image within reach of one (beyond it the scale is extrapolated)."""
    source: str
    samples: int
    reach: float

    @classmethod
    def of_samples(cls, samples, reach_of_long_side, dist=None):
        """Evidence of `samples` (H,W), NaN where none. dist: the distance of each pixel to the
        nearest sample (`confidence.sample_distance`), when the caller has it."""
        from magp_ros.engine.confidence import sample_distance

        have = np.isfinite(samples)
        if not have.any():
            return cls("none", 0, 0.0)
        dist = sample_distance(have) if dist is None else dist
        near = dist <= reach_of_long_side * max(have.shape)
        return cls("samples", int(have.sum()), float(near.mean()))

    def supports_scale(self, tuning):
        if self.source == "depth":
            return True
        return (self.source == "samples" and self.samples >= tuning.scale_min_samples
                and self.reach >= tuning.scale_min_reach)


@dataclass
class Reconstruction(Mapping):
    """The Reconstructor's result, in metres and the world frame of the given extrinsics (else
    camera 0's). Also a read-only mapping (`out["depth"]`) for callers written against dicts."""
    depth: np.ndarray            # (V,H,W) float32 metres
    confidence: np.ndarray       # (V,H,W) float32, see magp_ros.engine.confidence
    K: np.ndarray                # (V,3,3) float64, the given ones where given
    cam_to_world: np.ndarray     # (V,4,4) float64, the given ones where given
    points: np.ndarray | None    # (V,H,W,3) float32 world points, None with points=False
    tokens: np.ndarray           # (V,T,C+4) float32 geometry tokens
    scale: float                 # the network's scale s, metres
    scale_mode: int              # which metric input set s (model.metric_scale)
    rig_points: dict             # view -> pixels with depth from the rig
    pose_matches: dict           # view -> matches supporting its matched pose
    given: dict                  # "K", "pose", "depth": (V,) bool, what was given
    scale_reliable: np.ndarray = None   # (V,) bool: the view's metric scale rests on enough consistent evidence
    scale_evidence: tuple = ()   # per view, the ScaleEvidence it was judged on
    plan: Plan | None = None
    stages: tuple = field(default_factory=tuple)   # the stages that ran

    def __getitem__(self, key):
        if key not in self._keys():
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self):
        return iter(self._keys())

    def __len__(self):
        return len(self._keys())

    @classmethod
    def _keys(cls):
        return tuple(f.name for f in fields(cls))
