# A recipe for one GPU (not used for the shipped weights). From the repo root:
#
#   PYTHONPATH=. PYTHONUNBUFFERED=1 OMP_NUM_THREADS=1 python3 -m magp_ros.training.train \
#     --config magp_ros/weights/train_gpu.yaml --init magp_ros/weights/magp.safetensors \
#     --out /tmp/magp_gpu --budget-min 7 --anneal-by-budget --export /tmp/magp_gpu/magp.safetensors
#
# then magp_eval --split validation with the new weights against the shipped ones; ship only
# if nothing regresses. Scenes are made by 14 CPU processes (38.6 samples/s on one core for
# this config), so the GPU wants many cores for data.
seed: 7
steps: 20000          # the schedule ends at --budget-min first (--anneal-by-budget)
batch: 32
lr: 0.0004
warmup: 100
sizes: [[128, 96], [128, 96], [192, 144]]
views: [1, 2, 2, 2, 2, 3, 4]
p_drop_camera: 0.5
p_drop_pose_only: 0.25
p_drop_depth: 0.5
p_rig_features: 0.3
depth_modes: [realistic, sparse, scanlines, dense]
msea_alpha: [0.25, 4.0]
threads: 2
workers: 14
device: cuda
log_every: 25
ckpt_every: 500
