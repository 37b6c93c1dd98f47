"""Checks of the embedded simulator (lcdbench.sim) against real data and against its own record.

They use the rest of lcdbench (KITTI reader, sim dataset, mapper), which lcdbench.sim itself
must not import.

revisit_stats.py  revisit geometry of a trajectory (offsets, headings), real vs simulated
topview_stats.py  top-view statistics of local maps of a few scans, real vs simulated
sources.py        the digest of the code that determines simulated scans and poses (recorded
                  as lcdbench.sim.config.SIM_SOURCE_DIGEST)
fingerprint.py    digests of simulated poses and freshly cast scans, to compare two commits
"""
