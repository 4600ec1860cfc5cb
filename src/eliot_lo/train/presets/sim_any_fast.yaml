# A fourth stage tried on the any-sensor recipe (not in the shipped weights): sim_any_tune's
# schedule, started from the shipped (sim_any_wide) weights by trainer.init_weights, on
# twenty-four fast turning worlds (sequences 80-103: mean speed 13.6-17.4 m/s and 80-130 deg
# of turns in 150 frames; VLP-16, HDL-64, HDL-32 and OS-128, fourteen of them with motion
# distortion and moving vehicles) beside the third stage's twenty worlds and a shortened
# replay of the first stage's drives. Why: on fresh random drives the network drifted on the
# fast drive that turns, in every sensor and distortion variant. Outcome on the fresh suite of
# benchmarks/bench_generalise.py: that drive improved, a fast straight drive broke; the data
# commands and figures are in benchmarks/results/2026-12-22-cpu2/generalise_fast.md.
name: sim_any_fast
extends: sim_any_tune
data:
  train_sequences: ["00", "05", "11", "12", "13", "14", "15",
                    "30", "31", "32", "33", "34", "35", "36", "37", "38", "39", "40", "41",
                    "42", "43", "44", "45", "46", "47", "48", "49",
                    "80", "81", "82", "83", "84", "85", "86", "87", "88", "89", "90", "91",
                    "92", "93", "94", "95", "96", "97", "98", "99", "100", "101", "102", "103"]
trainer:
  max_steps: 4000
