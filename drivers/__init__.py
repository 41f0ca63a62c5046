"""Device protocol drivers, one module per wire protocol: the CAN I/O node (its DBC and
codec, the python-can client), the Bota serial F/T sensor, Linux counters and PWM in sysfs.
They know wire units and nothing above them.
"""
