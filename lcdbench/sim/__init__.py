"""The embedded LiDAR simulator (SIMULATED data; the `sim` dataset is in lcdbench.datasets.sim).

It imports nothing else of lcdbench; its comparisons with KITTI are in lcdbench.simcheck.

config.py     sequence table (lengths, revisit styles), sensor and city parameters, SIM_VERSION
roads.py      the road grid and routes with same- and opposite-direction revisits
trajectory.py rounded lane paths, speed profiles at 10 Hz, poses on the sloped ground
world.py      the static world: boxes, vertical cylinders, ground plane, reflectance raster, slots
dynamics.py   what changes with time: parked cars and small objects per slot, traffic, pedestrians
traffic.py    building a scenario's dynamics (traffic kept clear of the ego car)
boxcast.py    analytic ray casting of the moving boxes, per frame, in a window of the beam pattern
placer.py     placement bookkeeping (roads kept clear, solids kept apart)
city.py       what stands along the streets: buildings, trees, shrubs, fences, clutter, parking slots
scenario.py   a sequence's poses plus the recipe of its world (procedural or along a route)
sensor.py     HDL-64E beam pattern and return model, ray cast with Open3D's RaycastingScene
              (static world, porous surfaces passed through) plus the moving boxes
oracle.py     an independent analytic numpy caster that checks sensor.py in the tests
"""
