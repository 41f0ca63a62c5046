"""The controller and the fixed-rate firmware loop that wires HAL roles to the control core.
Built in issues #3 and #4; nothing here yet.
"""
