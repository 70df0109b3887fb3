# Phase 2 of the shipped weights: resumed from phase 1 (train_config.yaml) at step 1836.
seed: 1
steps: 4600
batch: 8
lr: 0.0006
sizes: [[128, 96], [128, 96], [128, 96], [192, 144]]
views: [1, 2, 2, 2, 2, 3, 4]
p_drop_camera: 0.5
p_drop_pose_only: 0.25
p_drop_depth: 0.5
depth_modes: [realistic, sparse, scanlines, dense]
msea_alpha: [0.25, 4.0]
threads: 2
workers: 1
