"""Configuration (``gen.config``): bad configurations are rejected with the parameter named."""

import pytest

from gen.config import AdrcConfig, ConfigError, preset


@pytest.mark.parametrize("changes,match", [
    ({"channels": 0}, r"channels = 0 is out of range: allowed 1 <= channels <= 8"),
    ({"period_s": 48.01e-6}, r"period_s = 4\.801e-05 is 2400\.5\d* clock cycles"),
    ({"fal_p_xmax_counts": 1000}, r"fal_p_xmax_counts = 1000 must be a power of two: "
                                  r"allowed 1, 2, 4, \.\.\., 1048576"),
    ({"tf_segments": 3}, r"tf_segments = 3 must be a power of two: allowed 1, 2, 4, \.\.\., 64"),
    ({"observer_form": "predictor"}, r"observer_form = 'predictor' must be one of"),
    ({"wo": -1.0}, r"wo = -1\.0 is out of range"),
    ({"delta_p": 5000.0}, r"delta_p = 5000\.0 is out of range"),
    ({"data_bits": 12}, r"data_bits = 12 is out of range: allowed 18 <= data_bits"),
])
def test_config_rejects(changes, match):
    with pytest.raises(ConfigError, match=match):
        preset("simulation", **changes)


def test_config_type_errors():
    with pytest.raises(TypeError, match="channels must be an integer"):
        AdrcConfig(channels=3.0)
    with pytest.raises(TypeError, match="feedforward must be a bool"):
        AdrcConfig(feedforward=1)


def test_unknown_preset():
    with pytest.raises(ConfigError, match=r"preset = 'fast' must be one of 'simulation', "):
        preset("fast")
