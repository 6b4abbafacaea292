"""The measurements a slave received in a step, as logged in ``infos``, and back to arrays.

``infos[slave]["measurements"]`` holds enough to rerun the estimators offline on the log
(:func:`measurements_from_infos`) and get the pipeline's estimates again.
"""

from __future__ import annotations

import numpy as np

from coop_auv_env.simulator import StepResult
from estimators import Motion, Ranges


def slave_measurements(step: StepResult, i: int, env: int = 0) -> dict:
    """Slave ``i`` of env ``env``: its measurements of ``step``: sensors, its step ``motion``
    and each master's ping (``None`` where nothing was heard)."""
    r, log = step.ranges, step.ping_log
    row = env * log.heard.shape[1] + i  # the estimators' row of this slave
    pings = [
        {
            "range": float(r.range[row, j]),
            "sigma": float(r.sigma[row, j]),
            "master_position": r.anchor[row, j].copy(),
            "depth_difference": float(r.depth_difference[row, j]),
            "offset": r.offset[row, j].copy(),
            "fraction": float(r.fraction[row, j]),
            "travelled": float(r.travelled[row, j]),
            "navigation_sigma": float(log.navigation_sigma[env, i, j]),
            "send_time": float(log.send_time[env, i, j]),
            "reception_time": float(log.reception_time[env, i, j]),
        }
        if r.mask[row, j]
        else None
        for j in range(r.slots)
    ]
    return {
        "speed": float(step.slave_speed[env, i]),
        "heading": float(step.slave_heading[env, i]),
        "depth": float(step.slave_depth[env, i]),
        "motion": {
            "displacement": step.slave_motion.displacement[row].copy(),
            "covariance": step.slave_motion.covariance[row].copy(),
        },
        "ranges": pings,
    }


def measurements_from_infos(infos: dict, slaves: list[str]) -> tuple[Motion, Ranges]:
    """The batched ``Motion`` and ``Ranges`` of one step rebuilt from its ``infos``."""
    logged = [infos[agent]["measurements"] for agent in slaves]
    motion = Motion(
        np.stack([m["motion"]["displacement"] for m in logged]),
        np.stack([m["motion"]["covariance"] for m in logged]),
    )
    empty = Ranges.empty(len(slaves), len(logged[0]["ranges"]))
    fields = {
        "range": empty.range,
        "sigma": empty.sigma,
        "depth_difference": empty.depth_difference,
        "fraction": empty.fraction,
        "travelled": empty.travelled,
    }
    anchor, offset, mask = empty.anchor, empty.offset, empty.mask
    for i, m in enumerate(logged):
        for j, ping in enumerate(m["ranges"]):
            if ping is not None:
                for name, array in fields.items():
                    array[i, j] = ping[name]
                anchor[i, j], offset[i, j], mask[i, j] = ping["master_position"], ping["offset"], True
    return motion, Ranges(anchor=anchor, offset=offset, mask=mask, **fields)
