# A fourth stage tried on the any-sensor recipe (not in the shipped weights): sim_any_wide's
# data, started from the sim_any_wide weights (trainer.init_weights, given on the command
# line), with half the pairs mirrored (augment.mirror_prob: y -> -y, the label conjugated), at
# a lower learning rate. Why: on fresh fast drives the network's yaw error leaned one way,
# growing with speed (about -0.03 deg per metre of motion between scans, on left and right
# turns alike): a lean the simulator's one traffic side can teach. The mirrored street has the
# near structure on the other side. Measured on the fresh drives of
# benchmarks/bench_generalise.py (--suite fresh): no gain over sim_any_wide (mean t_rel 1.71 %
# either way; five or six of the 18 drives above 2 % either way), so the shipped weights stop
# at sim_any_wide. The data commands are in eliot_lo/weights/README.md.
name: sim_any_mirror
extends: sim_any_wide
augment:
  mirror_prob: 0.5
optim:
  lr: 1.5e-4
  warmup_steps: 100
trainer:
  max_steps: 2000
