"""PettingZoo environment of cooperative AUV localization by acoustic time-of-flight.

``from coop_auv_env import coop_auv_v0; env = coop_auv_v0.parallel_env()``, or, once this
package is imported, ``pettingzoo.make("parallel", ENV_ID)`` (``"aec"`` for the AEC view).
"""

import pettingzoo

from coop_auv_env import coop_auv_v0
from coop_auv_env.config import EnvConfig, make_config

ENV_ID = "coop_auv/CoopAUV-v0"

if ENV_ID not in pettingzoo.parallel_registry:
    pettingzoo.register("parallel", ENV_ID, entry_point="coop_auv_env.coop_auv_v0:parallel_env")
    pettingzoo.register("aec", ENV_ID, entry_point="coop_auv_env.coop_auv_v0:env")

__all__ = ["ENV_ID", "EnvConfig", "coop_auv_v0", "make_config"]
