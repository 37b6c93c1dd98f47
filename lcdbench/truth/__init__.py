"""Loop ground truth: which frames of a sequence are true loops, under the rules papers use.

rules.py        the distance rule (radius, ground plane or 3D) and the exclusion (frames, seconds,
                metres travelled), as pairs and candidate masks
overlap.py      the overlap rule of OverlapNet (range images, overlap of scan pairs, its cache)
ground_truth.py GroundTruth: the loop pairs, candidates and correctness of one sequence
stats.py        per-sequence counts and revisit geometry (what `lcdbench truth` prints)
pairs_csv.py    the loop pairs as CSV
"""
