# CPU training of the `small_c2f` network (intensity-free input, voxel budget, coarse pass;
# see eliot_lo/model/presets/small_c2f.yaml) on simulated KITTI-layout sequences of several
# sensors: HDL-64 along KITTI 00-06 and random drives, HDL-32, VLP-16, OS-128 and HDL-64 with
# uniform beams, with motion distortion and moving vehicles in the mix. Produces the shipped
# default weights; the data commands are in eliot_lo/weights/README.md.
# Choices:
# * frame skips 1-4 with pairs up to 6 m apart (data.max_motion): every 2nd / 3rd scan,
#   dropped scans, hard stops and 5 Hz sensors are in the training motions.
# * validation on HDL-64 along KITTI 07 and a VLP-16 random drive (21).
# * losses as sim_cpu_flow's, and the coarse pass supervised alike (w_init).
# * one thread: one process per core is steadier on a shared 2-core machine.
# * 512 keypoints (small_flow's; small_c2f runs 1024): half the step time on 2 cores. The
#   exported file runs at small_c2f's count: `eliot export --keypoints 1024`.
# * the sensor mount augmentation (augment.mount_*): the real HDL-32 pair of
#   tests/data/small_gicp_pair sits ~2.3 m above its ground; without it the network keyed
#   on the simulator's one mounting height.
name: sim_any
model:                       # eliot_lo/model/presets/small_c2f.yaml, trained at 512 keypoints
  preset: small_c2f
  set_abstraction: {n_key: 512}
data:
  train_sequences: ["00", "01", "02", "03", "04", "05", "06", "11", "12", "13", "14", "15",
                    "16", "17", "18", "19", "20"]
  val_sequences: ["07", "21"]
  frame_skips: [1, 2, 3, 4]
  max_motion: 6.0
  num_points: null           # the model's input.num_points (4096) and max_range (30 m)
  num_workers: 1
augment:
  point_noise_std: 0.01
  perturb_prob: 0.5
  perturb_cloud: q
  perturb_max_rotation_deg: 1.0
  perturb_max_translation: 0.2
  mount_prob: 0.5            # other sensor heights and tilts than the simulator's 1.73 m
  mount_max_height: 0.6
  mount_max_tilt_deg: 3.0
loss:
  w_d: 1.0
  w_r: 10.0
  w_corr: 1.0
  corr_cap: 1.0
  w_coarse: 0.5
  w_init: 0.5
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
  threads: 1
val:
  every_n_steps: 500
  segment_lengths: [100.0, 200.0]
  step_size: 10
