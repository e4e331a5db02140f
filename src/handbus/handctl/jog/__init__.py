"""Jogging an axis by hand for `handctl jog` (docs/calibration.md, "handctl jog").

``keys``: raw key presses from the terminal; ``jog_session``: keys -> velocity setpoint,
the dead-man and the limits, the readout line; ``axes``: the servo of a local rig or one
behind a daemon; ``runner``: the interactive and timed loops.
"""
