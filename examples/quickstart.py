"""One episode of coop_auv_v0 with a scripted master; prints the slaves' DR, EKF and MHE errors.

    python examples/quickstart.py [--preset realistic|paper] [--seed 0] [--steps 200]

The master steers to circle the centroid of the slaves' reported estimates at 300 m (from its
observation only); slaves follow their missions (zero action).
"""

import argparse

import numpy as np

from coop_auv_env import coop_auv_v0
from coop_auv_env.observations import MASTER


def circle_reported_centroid(observation: np.ndarray, n_slaves: int, radius: float = 300.0) -> np.ndarray:
    """Full speed; turn so the centroid stays at ``radius`` on the left (master obs layout)."""
    fields = MASTER.unpack(observation, n_slaves=n_slaves)
    cos_h, sin_h = fields["heading"]
    relative = fields["relative"].mean(axis=0)  # reported centroid - own position
    distance = np.linalg.norm(relative)
    bearing = np.arctan2(relative[1], relative[0]) - np.arctan2(sin_h, cos_h)
    # steer to put the centroid abeam (90 deg left), correcting in or out by the distance error
    error = np.angle(np.exp(1j * (bearing - np.pi / 2))) + np.clip((distance - radius) / radius, -1, 1)
    return np.array([1.0, np.clip(2.0 * error, -1.0, 1.0)], dtype=np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="realistic", choices=["realistic", "paper"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    env = coop_auv_v0.parallel_env(preset=args.preset, max_cycles=args.steps)
    observations, _ = env.reset(seed=args.seed)
    n = env.config.n_slaves
    errors, ret = {"dr": [], "ekf": [], "mhe": []}, 0.0
    while env.agents:
        actions = {"master_0": circle_reported_centroid(observations["master_0"], n)}
        observations, rewards, _, _, infos = env.step(actions)
        ret += rewards["master_0"]
        for name in errors:
            errors[name].append([infos[s]["errors"][name] for s in env.slaves])
    print(f"coop_auv_v0 preset={args.preset} seed={args.seed}: {n} slaves, {args.steps} steps")
    print(f"{'estimator':<10}{'RMSE (m)':>10}{'final (m)':>11}")
    for name, e in errors.items():
        e = np.array(e)
        print(f"{name.upper():<10}{np.sqrt((e**2).mean()):>10.2f}{np.sqrt((e[-1] ** 2).mean()):>11.2f}")
    print(f"master return: {ret:.2f}; acoustic contact: {infos['master_0']['contact_fraction']:.2f}")


if __name__ == "__main__":
    main()
