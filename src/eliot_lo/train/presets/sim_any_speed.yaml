# A stage tried on the any-sensor recipe after sim_any_fast: sim_any_tune's schedule, started
# from the shipped (sim_any_wide) weights by trainer.init_weights, on sim_any_fast's data
# (twenty-four fast turning worlds, sequences 80-103, the third stage's twenty worlds and a
# shortened replay of the first stage's drives) plus twelve fast straight worlds (sequences
# 104-115: mean speed 13-22 m/s and under 15 deg of turns in 150 frames; VLP-16, HDL-64,
# HDL-32 and OS-128, six of them with motion distortion and moving vehicles). Why: trained
# on fast turning worlds alone, the network learned that speed comes with yaw and drifted on a
# fast straight drive. The data commands and figures are in
# benchmarks/results/2026-12-22-cpu2/generalise_fast_straight.md.
name: sim_any_speed
extends: sim_any_tune
data:
  train_sequences: ["00", "05", "11", "12", "13", "14", "15",
                    "30", "31", "32", "33", "34", "35", "36", "37", "38", "39", "40", "41",
                    "42", "43", "44", "45", "46", "47", "48", "49",
                    "80", "81", "82", "83", "84", "85", "86", "87", "88", "89", "90", "91",
                    "92", "93", "94", "95", "96", "97", "98", "99", "100", "101", "102", "103",
                    "104", "105", "106", "107", "108", "109", "110", "111", "112", "113",
                    "114", "115"]
trainer:
  max_steps: 4000
