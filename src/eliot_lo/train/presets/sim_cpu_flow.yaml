# CPU training of the `small_flow` network (kNN flow embedding + weighted-Kabsch head) on
# simulated KITTI-layout sequences, 2 CPU cores. See eliot_lo/weights/README.md for the
# data commands and the measured learning curve.
name: sim_cpu_flow
model: small_flow            # eliot_lo/model/presets/small_flow.yaml
data:
  train_sequences: ["00", "01", "02", "03", "04", "05", "06"]
  val_sequences: ["07"]
  frame_skips: [1]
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
optim:
  lr: 1.0e-3
  warmup_steps: 100
  min_lr_ratio: 0.05
trainer:
  max_steps: 3000
  batch_size: 4
  gradient_clip_val: 1.0
  checkpoint_every_n_steps: 250
  log_every_n_steps: 10
  progress_bar: false
val:
  every_n_steps: 250
  segment_lengths: [100.0, 200.0]
  step_size: 10
