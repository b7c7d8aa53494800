"""The PWM code model (``gen.board``)."""

from gen.board import pwm_code
from gen.config import preset
from gen.design import derive

CFG = preset("experiment", channels=1)


def test_pwm_code_full_scale_is_supply():
    d = derive(CFG)
    fs = 2 ** 15 - 1
    assert pwm_code(d.u_limit_raw, d.u_limit_raw) == fs
    assert pwm_code(-d.u_limit_raw, d.u_limit_raw) == -fs
    assert pwm_code(0, d.u_limit_raw) == 0
    for u in (1, 4095, 12345, 98303, -777):
        assert abs(pwm_code(u, d.u_limit_raw) - u * fs / d.u_limit_raw) <= 0.5 + 1e-3
