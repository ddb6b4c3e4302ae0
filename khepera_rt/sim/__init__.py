"""The simulated Khepera II: arenas, kinematics and sensors, and its serial firmware.

Two ways to drive the same simulated robot:

* in-process, on a virtual clock, as fast as the CPU allows::

      fw = make_firmware("default", seed=0)
      fw.advance_to(0.1)
      fw.receive(b"N\\n")      # -> b"n,12,0,...\\r\\n"

* as its own process behind a pseudo-terminal that any serial client opens like
  ``/dev/ttyUSB0`` (``khepera-rt sim``; :func:`khepera_rt.sim.pty.spawn_sim_process`).

For the same seed and the same commands at the same (10 ms-quantised) times both give the
same readings.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from khepera_rt.sim.arena import Arena, ArenaError, load_arena, shipped_arenas

if TYPE_CHECKING:
    from khepera_rt.sim.firmware import (
        DeviceVanished,
        FaultPlan,
        SimulatedFirmware,
        make_firmware,
    )
    from khepera_rt.sim.robot import SimulatedKhepera

__all__ = [
    "Arena",
    "ArenaError",
    "DeviceVanished",
    "FaultPlan",
    "SimulatedFirmware",
    "SimulatedKhepera",
    "load_arena",
    "make_firmware",
    "shipped_arenas",
]

_LAZY = {
    "DeviceVanished": "khepera_rt.sim.firmware",
    "FaultPlan": "khepera_rt.sim.firmware",
    "SimulatedFirmware": "khepera_rt.sim.firmware",
    "make_firmware": "khepera_rt.sim.firmware",
    "SimulatedKhepera": "khepera_rt.sim.robot",
}
"""Names imported on first use: the robot and its firmware bring the engine and numba (about
0.2 s), which a process that only loads an arena (serve, the dashboard, a check) never needs."""


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value
