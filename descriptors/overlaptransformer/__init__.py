"""OverlapTransformer (Ma et al., RA-L 2022) trained in the harness, beside the BiGANs.

range_image.py  the scan's range image (rows and vertical field of view of the sensor model)
nets.py         the network: convolutional stem, transformer over the columns, NetVLAD + gating
loss.py         the lazy triplet loss
data.py         training range images of the training sequences, positives and negatives by distance
training.py     TrainConfig and the Trainer (checkpoints, resume, seeded)
heldout.py      held-out quality (Recall@1 under 1 m / 0.1 rad, positives ranked above negatives)
weights.py      the weights file: export, safe loading with key and shape checks
training_run.py one `lcdbench train --descriptor overlaptransformer` run, end to end
plugin.py       the descriptor plugin `overlaptransformer`
"""

#: The descriptor's name (torch-free, for the command line).
NAME = "overlaptransformer"
