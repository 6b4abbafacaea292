"""``make_config``'s validation: every bad value raises a ValueError naming the key and the allowed
range (non-finite and huge numbers included), ``inf`` only where it means something."""

import math

import pytest

from coop_auv_env.config import make_config


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"n_slaves": math.inf}, r"n_slaves: must be an integer in \[1, 256\], got inf"),
        ({"n_slaves": math.nan}, r"n_slaves: must be an integer in \[1, 256\], got nan"),
        ({"n_slaves": 2.5}, r"n_slaves: must be an integer in \[1, 256\], got 2.5"),
        ({"n_slaves": 10**400}, r"n_slaves: must be an integer in \[1, 256\], got 1000"),
        ({"decision_interval": 10**400}, r"decision_interval: must be a number in \(0.0, 10000.0\]"),
        ({"range_sigma": -math.inf}, r"range_sigma: must be a number in \[0.0, 10000.0\], got -inf"),
        ({"max_range": math.nan}, r"max_range: must be a number in \(0.0, inf\], got nan"),
        ({"huber": math.inf}, r"huber: must be a number in \(0.0, inf\) or None, got inf"),
        ({"noise_bound": math.inf}, r"noise_bound: must be a number in \(0.0, inf\) or None, got inf"),
        ({"gate": math.nan}, r"gate: must be a number in \(0.0, inf\] or None, got nan"),
        ({"master_start_heading": math.nan}, r"master_start_heading: must be a number in \[-3.14"),
        ({"current": (10**400, 0.0)}, "current: must be a pair of finite numbers"),
        ({"current": (0.0, math.nan)}, "current: must be a pair of finite numbers"),
        ({"area": (0.0, 1e3, 0.0, math.inf)}, "area: must be finite"),
        ({"backend": ["fast"]}, r"backend: must be one of \('fast', 'casadi'\), got \['fast'\]"),
        ({"window": "6"}, r"window: must be an integer in \[1, 1000\], got '6'"),
    ],
)
def test_bad_values_name_the_key_and_the_allowed_range(overrides, message):
    with pytest.raises(ValueError, match=message):
        make_config(**overrides)


def test_inf_is_accepted_where_it_means_no_limit():
    config = make_config(max_range=math.inf, gate=math.inf)
    assert config.acoustic.max_range == math.inf and config.estimator.gate == math.inf


def test_a_rejected_configuration_leaves_the_next_one_as_fresh():
    fresh = make_config("paper", n_slaves=2)
    with pytest.raises(ValueError):
        make_config("paper", n_slaves=2, window=math.nan)
    assert make_config("paper", n_slaves=2) == fresh and make_config("paper").n_slaves == 3
