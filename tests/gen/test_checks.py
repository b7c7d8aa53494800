"""The one validator (``gen.checks``): message style, exception types, the caller's error class."""

import numpy as np
import pytest

from gen import checks
from gen.config import ConfigError


@pytest.mark.parametrize("call, exc, message", [
    (lambda: checks.check_int("channels", 0, 1, 8), ValueError,
     r"^channels = 0 is out of range: allowed 1 <= channels <= 8$"),
    (lambda: checks.check_int("channels", 2.0, 1, 8), TypeError,
     r"^channels must be an integer, not 2\.0$"),
    (lambda: checks.check_int("channels", True, 0, 8), TypeError,
     r"^channels must be an integer, not True$"),
    (lambda: checks.check_int("depth", 5, 8, None), ValueError,
     r"^depth = 5 is out of range: allowed depth >= 8$"),
    (lambda: checks.check_int("t", 9, 10, 20, note="why"), ValueError,
     r"^t = 9 is out of range: allowed 10 <= t <= 20 \(why\)$"),
    (lambda: checks.check_real("wo", 0.0, 0.0, 1e6, low_open=True), ValueError,
     r"^wo = 0\.0 is out of range: allowed 0\.0 < wo <= 1000000\.0$"),
    (lambda: checks.check_real("x", 1.0, None, 1.0, high_open=True), ValueError,
     r"^x = 1\.0 is out of range: allowed x < 1\.0$"),
    (lambda: checks.check_real("baud", -1, 0, low_open=True), ValueError,
     r"^baud = -1 is out of range: allowed baud > 0$"),
    (lambda: checks.check_real("tick_s", float("inf"), 0.0, 1.0), ValueError,
     r"^tick_s = inf is not finite: allowed 0\.0 <= tick_s <= 1\.0$"),
    (lambda: checks.check_real("f", "25k", 0.0), TypeError,
     r"^f must be a real number, not '25k'$"),
    (lambda: checks.check_pow2("n", 3, 1, 64), ValueError,
     r"^n = 3 must be a power of two: allowed 1, 2, 4, \.\.\., 64$"),
    (lambda: checks.check_pow2("n", 128, 1, 64), ValueError,
     r"^n = 128 is out of range: allowed 1 <= n <= 64$"),
    (lambda: checks.check_pow2("n", 4.0, 1, 64), TypeError, r"^n must be an integer, not 4\.0$"),
    (lambda: checks.check_bool("flag", 1), TypeError, r"^flag must be a bool, not 1$"),
    (lambda: checks.check_one_of("mode", "x", ("a", "b")), ValueError,
     r"^mode = 'x' must be one of 'a', 'b'$"),
])
def test_messages_name_parameter_value_and_range(call, exc, message):
    with pytest.raises(exc, match=message) as info:
        call()
    assert type(info.value) is exc


def test_error_class_is_the_callers():
    with pytest.raises(ConfigError, match=r"channels = 9 is out of range"):
        checks.check_int("channels", 9, 1, 8, error=ConfigError)
    # a wrong type stays a TypeError whatever the range error's class
    with pytest.raises(TypeError, match=r"channels must be an integer"):
        checks.check_int("channels", "3", 1, 8, error=ConfigError)


def test_accepted_values_come_back_unchanged():
    assert checks.check_int("seed", np.int64(7), 0, 10) == 7
    assert checks.check_real("x", np.float32(0.5), 0.0, 1.0) == np.float32(0.5)
    assert checks.check_real("x", 1.0, 0.0, 1.0) == 1.0          # bounds are inclusive
    assert checks.check_pow2("n", 64, 1, 64) == 64
    assert checks.check_one_of("mode", "b", ("a", "b")) == "b"
