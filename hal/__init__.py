"""Hardware abstraction layer: one abstract interface per device role (encoder bank,
force/torque sensor, brake amplifiers, clock) with a lifecycle, the shared reads that turn
raw device data into SI once, and the backend registry; the simulated robot is one backend
(``hal/sim``), chosen by name like the hardware ones.
"""
