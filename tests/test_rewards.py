"""Reward terms against hand-computed values."""

import numpy as np

from coop_auv_env import make_config
from coop_auv_env.rewards import distance_outside, master_rewards, slave_rewards


def test_distance_outside_the_area():
    area = (0.0, 100.0, 0.0, 50.0)
    points = np.array([[50.0, 25.0], [-3.0, 25.0], [104.0, 53.0], [100.0, 50.0]])
    np.testing.assert_allclose(distance_outside(points, area), [0.0, 3.0, 5.0, 0.0])


def test_master_reward_terms():
    config = make_config(area=(0.0, 2000.0, 0.0, 2000.0), max_range=1000.0, safety_distance=20.0)
    masters = np.array([[1000.0, 1000.0], [-100.0, 1000.0]])  # the second is 100 m out: half the ramp
    slaves = np.array([[1010.0, 1000.0], [1000.0, 1500.0], [1000.0, 1900.0]])
    errors = np.array([0.0, 25.0, 500.0])  # error terms 0, -0.5, -1 (capped)
    total, terms = master_rewards(config, errors, masters, slaves, np.array([[1.0, 0.0], [0.0, 0.0]]))
    np.testing.assert_allclose(terms["error"], [-0.5, -0.5])
    np.testing.assert_allclose(terms["area_exit"], [0.0, -0.5])
    np.testing.assert_allclose(terms["contact_loss"], [0.0, -0.1 * 3 / 3])  # all three beyond 1000 m of master 1
    np.testing.assert_allclose(terms["safety"], [-1.0, 0.0])  # slave 0 is 10 m from master 0
    np.testing.assert_allclose(terms["effort"], [-0.005, 0.0])
    np.testing.assert_allclose(total, sum(terms.values()))
    assert (total <= 0).all()


def test_slave_reward_is_error_plus_progress():
    config = make_config()
    nominal = config.mission.cruise_speed * config.decision_interval
    r = slave_rewards(config, np.array([0.0, 50.0]), np.array([nominal, 0.0]))
    np.testing.assert_allclose(r, [config.reward.progress_weight, -1.0])
