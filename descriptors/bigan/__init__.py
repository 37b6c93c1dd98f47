"""BiGAN descriptors (2D, 3D, Mix) and their training."""
