"""Hardware abstraction layer: one abstract interface per device role (encoder bank,
force/torque sensor, brake amplifiers, clock) and the backend registry, with the simulated
robot as one backend. Built in issue #3; nothing here yet.
"""
