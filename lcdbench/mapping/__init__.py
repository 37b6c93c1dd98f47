"""lcdbench.mapping."""
