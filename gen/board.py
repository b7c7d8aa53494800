"""Numbers of the board design that the gateware and the software both use: the u -> PWM code
scaling of :class:`hdl.board.BoardTop` (``pwm_code`` is its software model)."""

__all__ = ["PWM_CODE_WIDTH", "SCALE_SHIFT", "pwm_scale", "pwm_code"]

PWM_CODE_WIDTH = 16
# Scale constant precision of the u -> PWM code multiply: the rounding of the constant moves a
# code by < 2**-(SCALE_SHIFT - 17) counts at full scale.
SCALE_SHIFT = 24


def pwm_scale(u_limit_raw, code_width=PWM_CODE_WIDTH):
    full_scale = 2 ** (code_width - 1) - 1
    return round(full_scale * 2 ** SCALE_SHIFT / u_limit_raw)


def pwm_code(u_raw, u_limit_raw, code_width=PWM_CODE_WIDTH):
    """Software model of the u -> PWM code scaling (what the gateware computes)."""
    x = u_raw * pwm_scale(u_limit_raw, code_width)
    return (x + (1 << (SCALE_SHIFT - 1))) >> SCALE_SHIFT


