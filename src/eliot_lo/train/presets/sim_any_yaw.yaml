# The shipped weights' last stage: sim_any_speed (its data: the fast turning and fast
# straight worlds beside the third stage's, and its schedule, started from the previous
# weights by trainer.init_weights) with the rotation loss weighted 40 instead of 10. Why: on
# fast turning drives the network underestimated each pair's yaw; with L_r weighted 40 the
# fresh drives' mean r_rel fell from 1.56 to 1.36 deg/100 m and the two worst drives' t_rel by
# a third. Data commands and figures: benchmarks/results/2026-12-22-cpu2/generalise_yaw.md.
name: sim_any_yaw
extends: sim_any_speed
loss:
  w_r: 40.0
