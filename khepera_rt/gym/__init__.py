"""A Gymnasium interface to the simulated Khepera and the paper's task (issue 11, item 4).

Importing this package registers ``"khepera_rt/Khepera-v0"``::

    import gymnasium
    import khepera_rt.gym  # registers khepera_rt/Khepera-v0

    env = gymnasium.make("khepera_rt/Khepera-v0", arena="open", obs="state")
    envs = gymnasium.make_vec("khepera_rt/Khepera-v0", num_envs=64)  # one engine of 64 robots

(``gymnasium.make("khepera_rt.gym:khepera_rt/Khepera-v0")`` imports it by itself.  Gymnasium 1.x
has no plugin entry points, so there is no ``gymnasium.envs`` entry point to declare.)

Keyword arguments of ``make`` go to :class:`~khepera_rt.gym.env.KheperaEnv`: ``config`` (a
:class:`khepera_rt.config.Config`, default the paper's), ``arena`` (a shipped name or a TOML
path; default ``config.sim.arena``), ``obs`` (``"readings"`` or ``"state"``), ``dtype`` (of the
readings), ``render_mode`` (None or ``"rgb_array"``); and Gymnasium's ``max_episode_steps``
(default :data:`MAX_EPISODE_STEPS`).

The vector env: ``make_vec`` builds :class:`~khepera_rt.gym.vector.KheperaVectorEnv` (the
registration's ``vector_entry_point``, the default mode, or ``vectorization_mode=
"vector_entry_point"``): the N robots step in one simulator engine, each in its own copy of the
arena, with ``NEXT_STEP`` autoreset; sub-env ``i`` seeded ``s + i`` is the single env seeded
``s + i``, step for step.  ``vectorization_mode="sync"`` (a ``SyncVectorEnv``) or ``"async"``
(an ``AsyncVectorEnv``, one process an env) of single envs stay available, as the reference
it is checked against.
"""

from __future__ import annotations

from typing import Final

try:
    import gymnasium
except ImportError as exc:  # pragma: no cover - gymnasium is in the [gym] and [test] extras
    raise ImportError("khepera_rt.gym needs gymnasium: pip install 'khepera-rt[gym]'") from exc

from khepera_rt.gym.env import MAX_EPISODE_STEPS, OBS_KINDS, KheperaEnv
from khepera_rt.gym.vector import KheperaVectorEnv

__all__ = ["ENV_ID", "MAX_EPISODE_STEPS", "OBS_KINDS", "KheperaEnv", "KheperaVectorEnv"]

ENV_ID: Final = "khepera_rt/Khepera-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point="khepera_rt.gym.env:KheperaEnv",
        vector_entry_point="khepera_rt.gym.vector:KheperaVectorEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
    )
