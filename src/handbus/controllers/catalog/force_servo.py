"""The first paper's Fig. 7 PI force servo over the velocity-mode amp, as the composed
controllers here use it: critically damped for the rig's force-servo plant at the loop
period (handbus.controllers.laws.force_servo) unless kp/ki are given (then setpoint weight 1,
the textbook PI). Shared by the first paper's slip grasp, the second paper's giver and the
tactile contender: each tracks its own grasp-force reference with it."""

from __future__ import annotations

from handbus.controllers.catalog.spec import ParamSpec
from handbus.controllers.laws.force_servo import REFERENCE_RIG_PLANT, ForceServoPI, ForceServoPlant, critically_damped_gains

#: The servo's command limit, rad/s of motor speed (10 mm/s at the fingers, 4000 N/s of
#: grasp force on Kx = 80 N/rad): ample for eq. 12, a third of the reference amp's 300 rad/s.
SERVO_LIMIT_RAD_S = 50.0

#: The gains' parameters (None: critically damped).
SERVO_PARAMS = (
    ParamSpec("kp", None, "(rad/s)/N", "Fig. 7 PI: proportional gain (default critically damped)", 0.0, 100.0),
    ParamSpec("ki", None, "(rad/s)/(N s)", "Fig. 7 PI: integral gain (default critically damped)", 0.0, 1e5),
    ParamSpec("delay_periods", 1.0, "periods", "Fig. 7 PI: command delay the default gains allow for (a "
              "free-running loop over a real bus lags more than the one period of lock-step)", 1.0, 20.0),
)


def fig7_servo(params: dict, period_s: float, plant: ForceServoPlant = REFERENCE_RIG_PLANT) -> ForceServoPI:
    """Fig. 7's PI for ``plant`` at ``period_s`` (params: kp, ki, delay_periods; all optional)."""
    gains = critically_damped_gains(plant, period_s, round(params.get("delay_periods") or 1))
    kp, ki = params.get("kp"), params.get("ki")
    if kp is None and ki is None:
        return ForceServoPI(*gains, output_limit=SERVO_LIMIT_RAD_S)
    return ForceServoPI(gains.kp if kp is None else kp, gains.ki if ki is None else ki, 1.0,
                        output_limit=SERVO_LIMIT_RAD_S)
