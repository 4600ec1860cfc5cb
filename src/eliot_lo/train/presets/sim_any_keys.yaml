# A stage at the keypoint count the shipped weights run with: sim_any_yaw's data, losses and
# schedule with small_c2f's 1024 keypoints (the earlier stages trained at 512), started from
# the shipped weights by trainer.init_weights. Data commands and figures:
# benchmarks/results/2026-12-24-cpu2/keypoints.md.
name: sim_any_keys
extends: sim_any_yaw
model: small_c2f             # 1024 keypoints, as the shipped file runs
trainer:
  max_steps: 3000
