# Second stage of the any-sensor recipe: sim_any's data and losses, started from a sim_any
# run's weights (trainer.init_weights, given on the command line) with the sensor mount
# augmentation on from the first step and a lower learning rate on a new cosine schedule.
# The shipped default weights are sim_any (8000 steps) followed by this preset; the commands
# are in eliot_lo/weights/README.md.
name: sim_any_tune
extends: sim_any
optim:
  lr: 3.0e-4
  warmup_steps: 100
  min_lr_ratio: 0.05
trainer:
  max_steps: 4000
  init_weights: null         # trainer.init_weights=RUN/model.safetensors
