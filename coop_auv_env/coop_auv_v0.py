"""Versioned entry module of the environment, as PettingZoo's own envs have.

``parallel_env(**kwargs)`` is the native parallel env; ``env(**kwargs)`` its AEC view through
``parallel_to_aec`` (which adds PettingZoo's ``OrderEnforcingWrapper``); ``raw_env`` the class.
Keyword arguments are those of :class:`coop_auv_env.env.CoopAUVEnv`.
"""

from pettingzoo.utils.conversions import parallel_to_aec

from coop_auv_env.env import CoopAUVEnv

raw_env = CoopAUVEnv


def parallel_env(**kwargs) -> CoopAUVEnv:
    return CoopAUVEnv(**kwargs)


def env(**kwargs):
    return parallel_to_aec(CoopAUVEnv(**kwargs))
