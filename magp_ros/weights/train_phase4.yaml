# NOT SHIPPED (session 4): 3000 steps, 51 min; image+camera delta 0.637 -> 0.617 against the
# phase-3 weights, holes and image-only slightly better (MODEL_CARD, known problem 1).
# Phase 4: fine-tunes the phase-3 weights (--init) on the input the Reconstructor really gives a
# posed view without depth: a few hundred triangulated features, only where another camera
# sees, with noise and some wrong matches ('features' depth, p_rig_features). Phases 1-3 only
# ever saw sparse depth spread over the whole image at 1-5 %.
seed: 4
steps: 3000
batch: 8
lr: 0.0002
warmup: 50
sizes: [[128, 96], [128, 96], [128, 96], [192, 144]]
views: [1, 2, 2, 2, 2, 3, 4]
p_drop_camera: 0.5
p_drop_pose_only: 0.25
p_drop_depth: 0.5
p_rig_features: 0.8
depth_modes: [realistic, sparse, scanlines, dense]
msea_alpha: [0.25, 4.0]
threads: 1
workers: 1
