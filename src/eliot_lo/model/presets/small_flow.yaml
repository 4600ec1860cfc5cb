# `small_flow`: the CPU-trainable ELiOT correspondence network (HDL-64 scans with intensity,
# a random point budget; `small_c2f` extends it for any sensor). The `small`
# network's set abstraction and transformer encoder, with the paper's FPS-order pairing
# replaced by a kNN flow embedding over Q's points (irfe.mode 'knn') and the regression head
# by a point-to-plane Kabsch head over the learned soft correspondences (head.kind 'plane'),
# plus a second, finer correspondence pass around the first estimate (irfe.refine_radius);
# see eliot_lo/model/flow.py. Trained with `eliot train --config sim_cpu_flow`.
# Departures from `small` besides those: radii 0.75 / 1.5 m with 8 / 16 nearest neighbours
# (a local descriptor at every candidate point), 64-wide encoder, no decoder.
name: small_flow
seed: 0
input:
  num_points: 4096
  max_range: 30.0
  point_order: hash
set_abstraction:
  n_key: 512
  fps: bucket      # the shipped weights were trained with exact FPS; bucket: same spread, ~4 ms less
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
