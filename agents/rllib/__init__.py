"""``coop_auv_v0`` on Ray RLlib: the multi-agent env (:mod:`agents.rllib.env`), the envs and env
runners that sample it from the batched core (:mod:`agents.rllib.vector_env`) and training
(:mod:`agents.rllib.train`, ``coop-auv train --engine rllib``; docs/rllib.md). Needs the ``rllib``
extra (``pip install -e ".[rllib]"``); nothing outside this package imports Ray eagerly.
"""

from __future__ import annotations


def init_ray(address: str | None = None, num_cpus: int | None = None) -> bool:
    """Connect to the Ray cluster at ``address``, or start a new local one with ``num_cpus`` CPUs
    (no dashboard; never a cluster found on the machine); returns whether this call started Ray
    (so the caller shuts it down). Ray already running in this process (e.g. a test fixture's)
    is used as it is."""
    import ray

    if ray.is_initialized():
        return False
    if address is None:
        ray.init(address="local", num_cpus=num_cpus, include_dashboard=False)
    else:
        ray.init(address=address)
    return True
