"""Device protocol drivers, one module per wire protocol (CAN I/O node, serial F/T sensor,
Linux counter and PWM sysfs). Built in issue #5; nothing here yet.
"""
