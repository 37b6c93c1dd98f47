"""lcdbench.sim."""
