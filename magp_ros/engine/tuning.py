"""The tuned values of the geometry engine, in one place.

Every number below was chosen for accuracy (or accuracy per millisecond) on the synthetic
validation scenes, not derived: change one and the engine's results change. Each field has one
line of meaning here; what was measured for it lives in doc/tuning.md. The modules read them
from `TUNING`, the one instance:

    from magp_ros.engine.tuning import TUNING
    band = TUNING.tri_band_px

Try another setting with `dataclasses.replace(TUNING, tri_min_zncc=0.75)` passed where a
function takes it, or by editing the default here (and then doc/tuning.md).

Not here: format and protocol constants, unit conversions, API limits (`MAX_PIXELS`), numerical
guards (the 1e-6 against division by zero), the network's architecture (`MAGPConfig`,
`MonoConfig`: stored with the weights) and the Reconstructor's own values (reconstructor.py).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Tuning:
    # ---------------------------------------------------------------- features / triangulation
    tri_max_side: int = 400               # px: features are found on the image downscaled to this long side
    tri_n_features: int = 8000            # SIFT keypoints kept per view (many weak ones: floors and walls need samples)
    tri_sift_layers: int = 3              # SIFT octave layers of the rig's feature matching
    tri_contrast: float = 0.002           # SIFT contrast threshold (low: low-contrast surfaces get keypoints)
    tri_band_px: float = 2.0              # px at tri_max_side: epipolar band half-width a match must lie in
    tri_ratio: float = 0.8                # Lowe's ratio test among the candidates inside the band
    tri_min_parallax_deg: float = 0.5     # degrees: smaller ray angles give depths too uncertain to use
    tri_min_points: int = 5               # verified samples below this are no evidence of a view's scale
    tri_patch_r: int = 7                  # px at tri_max_side: photometric check on (2r+1)^2 patches
    tri_min_zncc: float = 0.8             # ZNCC a triangulated match's patch must reach on some plane orientation
    tri_plane_tilts: tuple = ((30, 8), (55, 8), (75, 12))   # (tilt degrees, azimuths) of the tried plane normals
    tri_neighbour_k: int = 6              # image neighbours a sample's log depth is compared with
    tri_neighbour_tol: float = 1.3        # depth ratio beyond which a sample disagrees with its neighbours' median or a stereo match
    tri_carry_only_fraction: float = 0.3  # valid-pixel share from which a posed view's depth is carried in, not matched
    tri_max_footprint: int = 8            # px: largest square one carried depth pixel covers in the other view
    tri_footprint_slack: float = 0.25     # px: a carried pixel up to 1 + this wide stays one pixel
    tri_gap_neighbours: int = 4           # filled of the 8 neighbours needed to close a gap in carried depth
    tri_noise_stride: int = 3             # px: sensor_noise reads every this-th pixel's filter response
    tri_denoise_sigma: float = 1.5        # grey levels per channel: sensor noise above which the grey image is blurred
    tri_denoise_blur: float = 0.8         # px: std of that Gaussian blur

    # ---------------------------------------------------------------- stereo (semi-global matching)
    stereo_max_axis_deg: float = 15.0     # degrees: optical axes of a stereo pair within this angle
    stereo_max_forward: float = 0.3       # share of the baseline allowed along the viewing direction
    stereo_min_depth_baselines: float = 2.0   # baselines: nearest depth searched when no samples bound it
    stereo_max_depth_samples: float = 2.0     # x farthest sample: disparities for deeper depths are dropped
    stereo_max_side: int = 640           # px: stereo pairs are matched on the image downscaled to this long side
    stereo_range_side: int = 250          # px: a pair's depth range and scale come from features found at this long side
    stereo_block: int = 5                 # px: SGBM block size
    stereo_p1: int = 8                    # SGBM P1 per block pixel (small disparity change penalty)
    stereo_p2: int = 32                   # SGBM P2 per block pixel (large disparity change penalty)
    stereo_disp12_max_diff: int = 1       # px: SGBM left-right check tolerance
    stereo_uniqueness: int = 10           # percent: SGBM margin of the best cost over the second
    stereo_speckle_window: int = 100      # px: SGBM speckle filter region size
    stereo_speckle_range: int = 2         # disparity units (1/16 px): SGBM speckle filter range
    stereo_min_disparity: float = 0.5     # px: smaller disparities are taken as unmatched

    # ---------------------------------------------------------------- propagation (seeded growth)
    grow_cells: int = 64                  # lattice cells across the grey image's long side
    grow_radius: int = 3                  # px: growth compares (2r+1)^2 patches
    grow_min_zncc: float = 0.85           # ZNCC a grown cell's patch must reach
    grow_min_std: float = 1.0             # grey levels: flatter patches are textureless and never grown
    grow_peak_margin: float = 0.05        # ZNCC margin over half a cell nearer or farther on the epipolar line
    grow_refine: tuple = (0.98, 1.02)     # depth factors the best plane's depth is retried at, nearer and farther
    grow_max_iters: int = 30              # growth steps (one cell ring each)

    # ---------------------------------------------------------------- fill (depth prior)
    fill_sparse_fraction: float = 0.1     # share of valid pixels below which depth is interpolated, not hole-filled
    fill_max_triangle_ratio: float = 1.5  # far/near depth ratio of a triangle's samples above which it is not interpolated (a depth edge)

    # ---------------------------------------------------------------- relative pose
    pose_n_features: int = 4000           # SIFT keypoints per view for pose matching (full resolution)
    pose_sift_layers: int = 5             # SIFT octave layers for pose matching (more wide-baseline matches than 3)
    pose_ratio: float = 0.85              # Lowe's ratio test of pose matching
    pose_min_inliers_depth: int = 12      # 3D / PnP inliers for a metric estimate to be reliable
    pose_min_inliers_image: int = 10      # epipolar inliers for an image-only estimate to be reliable
    pose_focal_grid: tuple = (0.42, 1.4, 21)  # (low, high of width, count): log grid of unknown focals (depth, PnP)
    pose_focal_guesses: tuple = (0.6, 0.85, 1.15)   # focals (of the width) of the loose 3D MSAC pass
    pose_msac_loose: float = 0.07         # of the depth: inlier distance of the loose 3D MSAC pass
    pose_msac_tight: float = 0.025        # of the depth: inlier distance of the final 3D MSAC and refits
    pose_irls_scale: float = 1.5          # x median residual: Cauchy scale of the focal-search IRLS
    pose_irls_floor: float = 1e-4         # of the depth: smallest Cauchy scale of that IRLS
    pose_focal_cost_clip: float = 0.03    # of the depth: residuals clipped at this in the focal cost
    pose_focal_near: float = 1.05         # x best cost: focal cells this close count as equally good
    pose_typical_focal: float = 0.8       # of the width: focal preferred among equally good cells
    pose_sparse_fraction: float = 0.3     # share of valid pixels below which depth is read at the nearest measurement
    pose_depth_reach_px: float = 2.0      # px: how far from a match a sparse depth measurement may lie
    pose_pnp_threshold: float = 0.004     # of the width (at least 1 px): PnP inlier reprojection error
    pose_pnp_refine_widen: float = 2.0    # thresholds: the second PnP refinement takes the matches within this
    pose_pp_sigma: float = 0.03           # of W, H: prior std of an unknown principal point's offset from the centre
    pose_fy_fx_sigma: float = 0.02        # prior std of log(fy / fx) of unknown intrinsics
    pose_image_focal_range: tuple = (0.45, 1.3)     # of the width: focal range searched from images alone
    pose_prior_given: float = 100.0       # weight of a given focal in the image-only focal search (firm)
    pose_prior_vanishing: float = 0.3     # weight of a vanishing-point focal estimate
    pose_prior_none: float = 0.05         # weight of the range's middle when there is neither
    pose_manhattan_grid: tuple = (0.4, 1.5, 36)     # (low, high of the width, count): focals tried by vanishing points
    pose_epipolar_px: float = 1.0         # px: epipolar inlier distance (F, E) and of a supporting match

    # ---------------------------------------------------------------- network input
    sweep_min_zncc: float = 0.6           # plane-sweep ZNCC a reliable match must exceed
    sweep_min_margin: float = 0.1         # ZNCC margin over the runner-up outside the winner's neighbourhood
    sweep_min_var: float = 1e-4           # grey variance ((0..1)^2) below which a window is textureless
    sweep_peak_planes: int = 2            # planes: the winner's neighbourhood the runner-up is not taken from
    sweep_lr_tol: float = 0.1             # relative depth disagreement allowed by the left-right check
    shift_min_fraction: float = 0.005     # share of reliable sweep pixels below which no scale shift is applied
    shift_min_pixels: int = 16            # reliable sweep pixels below which no scale shift is applied
    mono_resize: str = "nearest_exact"    # OpenCV interpolation (INTER_*) of images resized for the mono net

    # ---------------------------------------------------------------- the Reconstructor's composition
    holes_at_pixels: float = 0.25         # share of holes up to which the rig's depth of a view is corrected at its holes only
    stereo_scale_samples: int = 20        # triangulated features on a stereo pair's left view that set its scale
    stereo_near_margin: float = 1.5       # the sweep starts this many times nearer than the nearest sample
    stereo_sample_quantiles: tuple = (0.01, 0.99)   # quantiles of the samples taken as nearest and farthest
    samples_reach: tuple = (0.1, 0.15)    # of the long side: the samples' pass counts to the first, the prior alone from the second
    sample_accuracy: tuple = ((0.0, 0.95), (0.0125, 0.88), (0.035, 0.54), (0.075, 0.39), (0.125, 0.32),
                              (0.2, 0.32), (0.32, 0.30), (0.5, 0.30))   # (distance to the nearest sample of the long side, accuracy)
    prior_accuracy: float = 0.062         # accuracy of a view that takes the prior's shape whole
    fill_error_factor: tuple = (3.7, 30.0)   # error-rate ratio hole / measured pixel: (sparse input, dense input with holes)

    # ---------------------------------------------------------------- scale evidence
    scale_min_samples: int = 200          # rig samples a view's metric scale needs
    scale_min_reach: float = 0.4          # share of the image within samples_reach[1] of a sample the scale needs


TUNING = Tuning()
