# Third stage of the any-sensor recipe: sim_any_tune's schedule, started from the
# sim_any_tune weights (trainer.init_weights, given on the command line), on sim_any's data
# plus twenty more random worlds of 150 frames (sequences 30-49: VLP-16, HDL-64, HDL-32,
# OS-128 and HDL-64 with uniform beams, thirteen of them with motion distortion and moving
# vehicles, four of them fast VLP-16 / HDL-32 drives at 16-17 m/s). Why: the sim_any
# drives are few worlds, and on fresh random drives the network drifted where those had no
# cover (fast VLP-16 drives, distortion at speed).
# The data commands are in eliot_lo/weights/README.md.
name: sim_any_wide
extends: sim_any_tune
data:
  train_sequences: ["00", "01", "02", "03", "04", "05", "06", "11", "12", "13", "14", "15",
                    "16", "17", "18", "19", "20", "30", "31", "32", "33", "34", "35", "36",
                    "37", "38", "39", "40", "41", "42", "43", "44", "45", "46", "47", "48",
                    "49"]
trainer:
  max_steps: 4000
