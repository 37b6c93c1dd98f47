"""lcdbench.matchers."""
