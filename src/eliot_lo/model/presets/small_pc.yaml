# `small_pc`: the `small` preset (see small.yaml for how it departs from Table I) with
# set_abstraction.q_centres = p_keypoints: Q's raw features are grouped around P's keypoints
# (FlowNet3D / PointPWC style) instead of Q's own, so each IRFE token compares the same
# place in both scans. Not in the paper; an experiment against the mean-motion collapse of
# short CPU trainings.
extends: small
name: small_pc
set_abstraction:
  q_centres: p_keypoints
