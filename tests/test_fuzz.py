"""The quick fuzz profile: Hypothesis over every setting and over action sequences of every env id
(the long profile: ``scripts/fuzz.py``)."""

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from cat_gym.fuzzing import ENV_IDS, action_runs, check_episode, check_invalid_setting, invalid_setting, valid_settings

QUICK = settings(max_examples=6, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck),
                 phases=(Phase.explicit, Phase.generate))
"""Fixed examples (the same on every run), no shrinking (a failure shows the example as drawn: minutes saved)."""


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_valid_settings_build_and_run_and_bad_actions_are_refused_without_a_trace(env_id):
    @QUICK
    @given(valid_settings(env_id), st.integers(0, 2**31 - 1), action_runs(max_runs=6, max_length=40))
    def episode(env_settings, seed, runs):
        check_episode(env_id, env_settings, seed, runs, max_steps=150)

    episode()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_every_bad_setting_raises_a_value_error_naming_it(env_id):
    @settings(QUICK, max_examples=200)
    @given(invalid_setting(env_id))
    def refused(case):
        check_invalid_setting(env_id, *case)

    refused()


def test_what_fuzzing_found_stays_fixed():
    """Regressions of the fuzzing's findings: booleans, complex numbers and numeric strings were taken for
    actions; an infinite route length was accepted; the multi-agent BEV ignored the ego offset of its size
    (a 32 px BEV could not be built); a valid num_vehicles beyond a town's room failed at reset."""
    import math

    import numpy as np

    from cat_gym.envs.urban import check_action

    for bad in ([True, False], np.array([True, False]), [1j, 0.0], np.array([0.5 + 1j, 0.0]), ["0.1", "0.2"], np.array(["0.1", "0.2"]),
                np.array([0.1, 0.2], dtype=object)):
        with pytest.raises(ValueError, match="real numbers"):
            check_action(bad)
    assert check_action([1, -2]) == (1.0, -1.0) and check_action((np.float32(0.5), 0)) == (0.5, 0.0)
    for env_id in ENV_IDS:  # raises ContractError unless ValueError names the setting
        assert check_invalid_setting(env_id, {"route_length_m": (50.0, math.inf)}, "route_length_m") == 0
    assert check_episode("CatUrbanMulti-v0", {"bev_size": 32, "num_agents": 1}, 0, [(True, np.zeros(2, np.float32), 3)]) == (3, 1)
    for env_id in ("CatUrban-Teacher-v0", "CatUrbanMulti-v0"):
        with pytest.warns(RuntimeWarning, match="has room for"):
            assert check_episode(env_id, {"town": "Town01", "num_vehicles": 2000}, 0, [(True, np.zeros(2, np.float32), 2)]) == (2, 1)
