"""Filter consistency in coop_auv_v0: mean NEES of the slaves' EKF and MHE (2 is consistent).

    python examples/consistency.py [--episodes 4] [--steps 200] [--policy greedy]

Runs the realistic preset as it is and with its per-episode biases switched off (compass bias,
DVL scale factor, sound-speed error, master navigation drift): the filters estimate them, so
both NEES should be near 2.
"""

import argparse

import numpy as np

from agents.policies import make_policy
from coop_auv_env import coop_auv_v0

NO_BIASES = {"dvl_scale_bias_sigma": 0.0, "heading_bias_sigma": 0.0, "sound_speed_error": 0.0, "master_nav_drift": 0.0}


def mean_nees(episodes: int, steps: int, policy_name: str, **overrides) -> dict[str, float]:
    nees = {"ekf": [], "mhe": []}
    for seed in range(episodes):
        env = coop_auv_v0.parallel_env(max_cycles=steps, **overrides)
        observations, _ = env.reset(seed=seed)
        policy = make_policy(policy_name)
        policy.reset(env.config, seed)
        while env.agents:
            observations, _, _, _, infos = env.step({"master_0": policy.act(observations["master_0"])})
            for slave in env.slaves:
                for name, values in nees.items():
                    error = infos[slave]["estimates"][name] - infos[slave]["true_position"]
                    values.append(error @ np.linalg.solve(infos[slave]["covariances"][name], error))
    return {name: float(np.mean(values)) for name, values in nees.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--policy", default="greedy")
    args = parser.parse_args()
    for label, overrides in [("realistic", {}), ("realistic, biases off", NO_BIASES)]:
        nees = mean_nees(args.episodes, args.steps, args.policy, **overrides)
        print(f"{label:<24} mean NEES  EKF {nees['ekf']:6.1f}   MHE {nees['mhe']:6.1f}   (consistent: 2)")


if __name__ == "__main__":
    main()
