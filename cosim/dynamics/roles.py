"""What each quadrotor does in the coming steps, from its status, failure mode and setpoint watchdog.

:func:`make_plan` is the pure part of :class:`cosim.dynamics.quadrotor.QuadrotorDynamics`'s
role bookkeeping: flying drones fly the firmware's setpoint; failed ones land
(``land``) or lose their setpoints (``fall``), when the firmware's watchdog holds
the last setpoint, levels the drone after ``watchdog_level_s`` and cuts the motors
after ``watchdog_cutoff_s``; crashed drones and landed ones have their motors off;
absent ones are frozen. The plan holds until the next watchdog transition.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cosim.config.flight import ControllerConfig
from cosim.config.models import FailMode
from cosim.core.state import FloatArray, Status
from cosim.dynamics.controller import Watchdog, watchdog_phase

BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class Plan:
    """Per-drone roles for the coming steps (recomputed when statuses or failures change)."""

    simple: bool  # no drone holds a setpoint or lands: the firmware's setpoints as they are (the fast path)
    fly: BoolArray
    hold: BoolArray
    land: BoolArray
    level: BoolArray
    off: BoolArray
    frozen: BoolArray
    live: BoolArray  # may crash: neither absent nor crashed
    f_high: FloatArray  # (n,) motor limit of each drone, N (0: motors off)
    until: float  # the plan holds until this time (next watchdog transition)


def make_plan(status: NDArray[np.int8], crashed: BoolArray, fail_mode: list[FailMode | None], landed: BoolArray,
              elapsed_s: FloatArray, now: float, controller: ControllerConfig, f_max: float) -> Plan:
    """The roles of every drone from now on.

    Parameters
    ----------
    status : (n,) :class:`~cosim.core.state.Status` codes.  crashed : (n,) crashed (by the dynamics or the status).
    fail_mode : per drone, how its firmware failed (None: it did not).  landed : (n,) landed after failing.
    elapsed_s : (n,) time since each drone's last fresh setpoint, s.  now : time, s.
    controller : the watchdog's delays.  f_max : motor thrust limit, N.
    """
    failed = (status == Status.FAILED) & ~crashed
    modes = np.array([m == FailMode.FALL for m in fail_mode], dtype=bool)
    fall, land = failed & modes, failed & ~modes
    phase = np.where(fall, watchdog_phase(elapsed_s, controller), Watchdog.FRESH)
    frozen = status == Status.ABSENT
    fly = (status == Status.FLYING) & ~crashed
    off = crashed | frozen | (fall & (phase == Watchdog.CUT)) | (land & landed)
    live = ~frozen & ~crashed
    pending = elapsed_s[fall & (phase < Watchdog.CUT)]
    next_edge = np.where(pending < controller.watchdog_level_s, controller.watchdog_level_s,
                         controller.watchdog_cutoff_s)
    until = now + float((next_edge - pending).min()) if pending.size else np.inf
    hold, descend = fall & ~off, land & ~off
    level = fall & (phase == Watchdog.LEVEL)
    simple = not bool((hold | descend).any())
    return Plan(simple, fly, hold, descend, level, off, frozen, live, np.where(off, 0.0, f_max), until)
