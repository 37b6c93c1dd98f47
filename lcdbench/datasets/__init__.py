"""lcdbench.datasets."""
