# Fourth stage of the any-sensor recipe: sim_any_wide's data, started from the sim_any_wide
# weights (trainer.init_weights, given on the command line), with half the pairs mirrored
# (augment.mirror_prob: y -> -y, the label conjugated), at a lower learning rate. Why: on
# fresh fast drives the network's yaw error leaned one way, growing with speed (about
# -0.03 deg per metre of motion between scans, on left and right turns alike): a lean the
# simulator's one traffic side can teach. The mirrored street has the near structure on
# the other side. The data commands are in eliot_lo/weights/README.md.
name: sim_any_mirror
extends: sim_any_wide
augment:
  mirror_prob: 0.5
optim:
  lr: 1.5e-4
  warmup_steps: 100
trainer:
  max_steps: 2000
