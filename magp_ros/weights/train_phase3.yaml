# Phase 3: from the phase-2 weights (--init). In this phase's model the depth prior is the fill of magp_ros.engine.rig.fill (linear inverse-depth for sparse input), the
# plane sweep warps images (box ZNCC), and views without depth take the triangulated scale.
# The DPT head's last layer restarts from "no correction" because its prior changed.
seed: 3
steps: 2100   # the first 400 steps ran with 2600 (see the Makefile)
batch: 8
lr: 0.0004
warmup: 100
sizes: [[128, 96], [128, 96], [128, 96], [192, 144]]
views: [1, 2, 2, 2, 2, 3, 4]
p_drop_camera: 0.5
p_drop_pose_only: 0.25
p_drop_depth: 0.5
depth_modes: [realistic, sparse, scanlines, dense]
msea_alpha: [0.25, 4.0]
threads: 2
workers: 1
zero_init: [dpt_head.out.2]
