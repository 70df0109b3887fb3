# Training recipe of the shipped weights (magp_train --config this-file).
seed: 0
steps: 12000          # cosine schedule length
batch: 8
lr: 0.0006
sizes: [[128, 96]]    # model input (W, H) during training
views: [1, 2, 2, 2, 3, 4]
p_drop_camera: 0.5
p_drop_pose_only: 0.25
p_drop_depth: 0.5
depth_modes: [realistic, sparse, scanlines, dense]
msea_alpha: [0.25, 4.0]
threads: 2
workers: 1
