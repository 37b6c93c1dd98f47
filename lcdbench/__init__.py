"""lcdbench: a benchmark harness for LiDAR loop-closure detection.

The core (this package) imports neither torch nor open3d at import time; the modules that need
them import them inside their functions.
"""

__version__ = "0.1.0"
