"""The firmware: the fixed-rate loop that owns the read → update → write cycle, its state
machine and fault path, the pure controller in stages, telemetry, the systemd service
hooks, calibration procedures run as controllers, and the simulated runs the tools share.
"""
