# For a GPU lease (NOT RUN YET: no session so far was lent a GPU). One prepared command,
# from the repo root on the device machine (its python3 has torch, numpy, opencv, scipy,
# safetensors and pyyaml; nothing else is needed), inside the 15 minutes of device time:
#
#   PYTHONPATH=. PYTHONUNBUFFERED=1 OMP_NUM_THREADS=1 python3 -m magp_ros.training.train \
#     --config magp_ros/weights/train_gpu.yaml --init magp_ros/weights/magp.safetensors \
#     --out /tmp/magp_gpu --budget-min 7 --anneal-by-budget --export $OUT/magp.safetensors \
#     ; cp /tmp/magp_gpu/log.jsonl $OUT/
#
# then, here: magp_eval --weights <the returned magp.safetensors> on the validation split
# (scene indices 10^6 + j) against the shipped weights, and ship only if nothing regresses.
#
# Why: the shipped network passes its depth prior through unchanged. In image+camera, 57 % of
# the pixels lie outside the hull of the rig-triangulated samples, at delta<1.25 0.505 against
# 0.891 inside (session 7, MODEL_CARD known problem 1); only a better monocular network moves
# them. The CPU runs saw 45k samples in all. Here the scenes are made by 14 CPU processes
# (make_batch of this config: 38.6 samples/s, 1.2 batches of 32 a second, on one core here),
# about 17 batches/s together if the device's cores match: 7 minutes would be ~220k samples,
# about 5x what all CPU runs saw, on the phase-3 recipe with some rig-feature depth.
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
