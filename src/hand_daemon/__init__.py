"""hand_daemon: the service that owns a rig (hand-daemon) and the handctl tools (experiments,
calibration, jogging, bus watching). The top layer: it may use controllers, devices and, to run
the emulated rig, firmware_sim."""
