"""The simulated robot backend (physics, sensors, person, world)."""
