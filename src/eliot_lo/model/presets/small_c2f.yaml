# `small_c2f`: the `small_flow` correspondence network for the scans people have (the shipped
# default weights; trained with `eliot train --config sim_any`, see eliot_lo/weights/README.md).
# What differs from `small_flow`, and why:
# * input.in_features 0: intensity is not an input. Its scale differs by driver (KITTI
#   [0, 1], most PCD / ROS drivers 0-255 or wider) and by sensor; geometry alone carries
#   the motion.
# * input.budget voxel: 4096 voxel centroids of 0.3 m cubes, a hash-chosen subset: the same
#   density per surface area for 16 to 128 beams, and the same points on every run.
# * irfe.coarse_radius 6 m: a coarse pass on every 2nd keypoint says where the main pass
#   (3 m) and the refine pass (1.5 m) look, so the network follows up to ~5 m between scans.
# * set_abstraction.n_key 1024 (Table I's count): the shipped tensors were trained at
#   small_flow's 512 (the 2-core budget; the training presets pin it) and run at 1024, which
#   no parameter depends on. Twice the keypoints give the weighted fit twice the
#   correspondences: per-pair yaw noise fell by 12-38 % and the fresh drives' pooled error
#   from 1.95 / 1.20 to 1.30 / 0.86, at 1.2-1.5x the frame time
#   (benchmarks/results/2026-12-24-cpu2/keypoints.md). The eliot method's `keypoints`
#   setting runs other counts.
extends: small_flow
name: small_c2f
set_abstraction:
  n_key: 1024
input:
  in_features: 0
  budget: voxel
  voxel_size: 0.3
irfe:
  coarse_radius: 6.0
  coarse_k: 32
  coarse_stride: 2
