"""Defaults shared by the CLI and the library (one place for each)."""

DATASET = "sim"
MATCHER = "seqslam"
#: The matchers every bench cell runs under by default (issue 13: both in every table).
BENCH_MATCHERS = "seqslam,nearest"
RESULTS_DIR = "results"
TRAIN_SEQUENCES = "01-08"
SEED = 0
HELDOUT_SEQUENCE = "09"
#: `lcdbench score`: the protocol, and the feature distance (the Descriptor default, eq. 6).
SCORE_PROTOCOL = "revisit"
SCORE_DISTANCE = "sqeuclidean"
#: `lcdbench score --streaming auto`: the streaming matcher path above this many frames (the
#: full (n, n) float32 matrix of 10 000 frames is 400 MB; both paths give the same matches on the
#: same distances, tests/test_streaming.py).
STREAMING_FRAMES = 10_000
#: Test-time rotation search: query maps at this many headings (1 = no search).
ROTATIONS = 1
#: Map frame (mapper option `frame`): `heading` (axes turned with the viewpoint) or `world`.
MAP_FRAME = "heading"
