"""Defaults shared by the CLI and the library (one place for each)."""

DATASET = "sim"
MATCHER = "seqslam"
RESULTS_DIR = "results"
TRAIN_SEQUENCES = "01-08"
SEED = 0
