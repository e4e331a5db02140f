"""Proof that the emulator is the rig of the papers.

Three experiments run through the host drivers over CAN frames (the experiments' emulated rig,
handbus.experiments.runner.open_rig: handbus.devices.rig.Rig and the emulated rig's NodeHost
in the same process on an in-process link, lock-step at the rig's period) and compare what the drivers report with the papers:

- ``plant_response``: the servo amp + motor + harmonic drive velocity step against the
  second paper's eq. 7;
- ``weight_quantisation``: the held object's weight felt as friction on the F/T boards
  (first paper, f = f_left + f_right = m g) and the 12-bit resolution of Fx;
- ``slip_threshold``: the first paper's table experiment, held at the minimum grasp force
  F = m g / (2 mu) the object slips, held with margin it does not.

This package is test tooling: it sits above devices and firmware_sim and may read the
emulator's world for ground truth; nothing imports it.
"""
