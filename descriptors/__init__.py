"""Built-in descriptor plugins of lcdbench (installed as lcdbench.descriptors)."""
