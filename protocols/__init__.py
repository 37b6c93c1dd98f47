"""Protocol definitions as TOML files (installed as lcdbench.protocols)."""
