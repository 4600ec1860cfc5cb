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
extends: small_flow
name: small_c2f
input:
  in_features: 0
  budget: voxel
  voxel_size: 0.3
irfe:
  coarse_radius: 6.0
  coarse_k: 32
  coarse_stride: 2
