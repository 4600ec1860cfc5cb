# `small_flow_fast`: `small_flow` with 256 keypoints instead of 512 (both drawn by the bucket
# FPS sampler, set_abstraction.fps: bucket): ~46 ms a streamed frame with
# bf16 on these 2 CPU cores (21.7 Hz) against ~60 ms for `small_flow`. Measured, and not
# shipped: trained 8000 steps with `eliot train --config sim_cpu_flow model=small_flow_fast
# trainer.precision=bf16-mixed` (82 min, 1 thread), it is less accurate on held-out simulated
# drives (07: t_rel 3.90 % / r_rel 4.34 deg/100 m, 08: 5.61 / 4.96, 09: 1.70 / 2.12,
# 10: 2.74 / 2.64, random 101: 4.49 / 2.29, random 102: 2.75 / 1.89) than the shipped
# `small_flow` weights (see eliot_lo/weights/README.md).
name: small_flow_fast
seed: 0
input:
  num_points: 4096
  max_range: 30.0
  point_order: hash
set_abstraction:
  n_key: 256
  fps: bucket
  radii: [0.75, 1.5]
  nsample: [8, 16]
  mlp: [[16, 16, 32], [16, 16, 32]]
irfe:
  mode: knn
  k: 32
  q_points: 1024
  refine_radius: 1.5
  refine_k: 24
  radius: 3.0
  mlp: [64, 64]
pos_encoding:
  kind: nerf
  bounds_min: [-30.0, -30.0, -5.0]
  bounds_max: [30.0, 30.0, 5.0]
transformer:
  enc_layers: 1
  enc_dim: 64
  enc_heads: 4
  enc_ffn: 128
  enc_dropout: 0.0
  dec_dim: 64
  dec_n_query: 256
head:
  kind: plane
  weight_hidden: 64
