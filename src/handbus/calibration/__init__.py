"""Sensor calibration for `handctl calibrate` (docs/calibration.md, "handctl calibrate").

F/T board: gain tuning (``ft_gain_tuning``), a calibration matrix fitted by least squares
from known loads (``ft_matrix_fit``), verification against known loads (``ft_verify``), the
loads themselves (``load_plans``: what to apply; ``load_appliers``: who applies them, the
tool on the emulated rig or a person on the real one) and the procedure that runs them on
a brought-up rig (``ft_procedure``). Tactile array: baseline and dead/stuck taxels
(``tactile_check``).

The math modules take numbers and return numbers; only ``ft_procedure`` and
``tactile_procedure`` touch a rig.
"""
