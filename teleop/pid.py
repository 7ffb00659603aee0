"""PID position controllers, eqs. (3) and (4): ``tau = Kp e + Ki int(e) + Kd de/dt``, ``e = xr - x``.

Discretized as the stability analysis (``teleop.stability``) assumes: rectangular integral,
backward-difference derivative of the error (``step``); or, where the configuration says
``derivative: velocity``, the error's rate given as the reference's velocity less the robot's
measured one (``step_rate``, as the da Vinci Research Kit's PID takes it). The output saturates
at ``output_limit``; anti-windup by conditional integration: while the output is saturated, the
integral does not grow in the direction that deepens the saturation, and it is always bounded by
``integral_limit``.
"""

from __future__ import annotations


class PID:
    __slots__ = ("kp", "ki", "kd", "dt_s", "output_limit", "integral_limit", "integral", "_last_error", "saturated")

    def __init__(self, kp: float, ki: float, kd: float, dt_s: float, output_limit: float, integral_limit: float | None = None) -> None:
        self.kp, self.ki, self.kd, self.dt_s = kp, ki, kd, dt_s
        self.output_limit = output_limit
        # Default: the integral alone may produce at most the full output.
        self.integral_limit = integral_limit if integral_limit is not None else (output_limit / ki if ki > 0 else 0.0)
        self.integral = 0.0
        self._last_error = 0.0
        self.saturated = False

    def reset(self) -> None:
        self.integral = 0.0
        self._last_error = 0.0
        self.saturated = False

    def step(self, error: float) -> float:
        """One period: ``kd`` on the error's change since the last period."""
        return self.step_rate(error, (error - self._last_error) / self.dt_s)

    def step_rate(self, error: float, error_rate: float) -> float:
        """One period with the error's rate given (reference velocity less measured velocity), for ``kd``."""
        dt = self.dt_s
        self._last_error = error
        previous = self.integral
        integral = previous + error * dt
        limit_i = self.integral_limit
        if integral > limit_i:
            integral = limit_i
        elif integral < -limit_i:
            integral = -limit_i
        out = self.kp * error + self.ki * integral + self.kd * error_rate
        limit = self.output_limit
        if out > limit:
            self.saturated = True
            if error > 0.0:
                integral = previous  # conditional integration: do not wind further up
            out = limit
        elif out < -limit:
            self.saturated = True
            if error < 0.0:
                integral = previous
            out = -limit
        else:
            self.saturated = False
        self.integral = integral
        return out
