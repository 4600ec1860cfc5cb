# CPU training of the `small_flow` network (kNN flow embedding, point-to-plane Kabsch head;
# see eliot_lo/model/flow.py) on simulated KITTI-layout sequences on
# 2 CPU cores (HDL-64 scans only; the shipped weights now come from `sim_any`). Data
# commands:
#   R=data/sim_cpu_flow
#   for s in 00:0:800 05:0:600 02:0:600 06:0:600 01:0:400 03:0:400 04:0:271; do
#     IFS=: read id a b <<< "$s"; eliot simulate -t $id -s $id --frames $a:$b --out $R --no-progress; done
#   for sd in 11 12; do eliot simulate -t random --seed $sd -s $sd --frames 0:400 --out $R --no-progress; done
#   eliot simulate -t 07 -s 07 --frames 0:300 --out $R --no-progress
#   eliot train --config sim_cpu_flow --data $R --out runs/sim_cpu_flow
# Choices (measured on short runs, see the weights README):
# * loss: the paper's L_d + 10 L_r on the final pose, the correspondence loss (w_corr) for
#   dense supervision, and the first (Kabsch) pose with weight w_coarse.
# * lr 1e-3 (the regression preset's 2e-3 was ~10x too high for the paper head; the
#   Kabsch / plane head trains stably at 1e-3), AdamW, cosine to 5 %.
# * frame skips 1 and 2: motions up to twice a frame's, for faster drives and dropped scans.
# * threads 2: both cores for the one training process.
name: sim_cpu_flow
model: small_flow            # eliot_lo/model/presets/small_flow.yaml
data:
  train_sequences: ["00", "01", "02", "03", "04", "05", "06", "11", "12"]
  val_sequences: ["07"]
  frame_skips: [1, 2]
  num_points: null           # the model's input.num_points (4096) and max_range (30 m)
  num_workers: 1
augment:
  point_noise_std: 0.01
  perturb_prob: 0.5
  perturb_cloud: q
  perturb_max_rotation_deg: 1.0
  perturb_max_translation: 0.2
loss:
  w_d: 1.0
  w_r: 10.0
  w_corr: 1.0
  corr_cap: 1.0
  w_coarse: 0.5
optim:
  lr: 1.0e-3
  warmup_steps: 200
  min_lr_ratio: 0.05
trainer:
  max_steps: 8000
  batch_size: 4
  gradient_clip_val: 1.0
  checkpoint_every_n_steps: 250
  log_every_n_steps: 10
  progress_bar: false
  # precision: auto = 32-true on CPU (the shipped weights). bf16-mixed (AMX bf16 matmuls)
  # ran 0.36 s a step against 0.71 for 32-true in a 2-thread check here; its one long run
  # (with small_flow_fast, so not a like-for-like test) is in that preset's header.
  threads: 2
val:
  every_n_steps: 500
  segment_lengths: [100.0, 200.0]
  step_size: 10
