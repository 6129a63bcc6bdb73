"""The quadrotor step's state as named tuples of arrays: what :func:`cosim.dynamics.quadrotor_kernel.step` reads
and writes, by name (numba accepts named tuples as arguments; two arrays cannot be swapped unnoticed).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from cosim.core.jit import COMPILES, jit
from cosim.core.state import BoolArray, FloatArray

IntArray = NDArray[np.int64]
Stack = tuple[IntArray, FloatArray, IntArray]
"""A :func:`sparse_rows` stack: columns, values and counts of each row of each map."""


class Swarm(NamedTuple):
    """What a step advances, in place; shapes (n, ...).

    Attributes
    ----------
    attitude : (n, 4) unit quaternions, body to world.  position : (n, 3) m.  velocity : (n, 3) m/s.
    acceleration : (n, 3) mean over the last step, m/s^2.  body_rate : (n, 3) rad/s.
    z : (n, width) the fast state (:class:`~cosim.dynamics.rigid_body.FastState`).
    pid : (n, 6) velocity error, m/s, and its integral, m.  gust : (n, 3) gust velocity, m/s.
    yaw_sp_plus_pi : (n,) heading setpoint plus pi, rad.
    margin : (1,) lower bound on (gap - reach of collisions and downwash), m, carried between steps.
    """

    attitude: FloatArray
    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    body_rate: FloatArray
    z: FloatArray
    pid: FloatArray
    gust: FloatArray
    yaw_sp_plus_pi: FloatArray
    margin: FloatArray


class Inputs(NamedTuple):
    """This step's inputs and the drones' roles (:class:`~cosim.dynamics.roles.Plan`), written in before a step.

    Attributes
    ----------
    v_sp : (n, 3) velocity setpoints, m/s.  v_est : (n, 3) the drones' velocity estimates, m/s.
    kick : (n, 3) gust kicks, m/s.  motor_noise : (n, 4) relative thrust noise.
    level, off, frozen, live : (n,) bool roles.  f_high : (n,) motor limit of each drone, N (0: motors off).
    """

    v_sp: FloatArray
    v_est: FloatArray
    kick: FloatArray
    motor_noise: FloatArray
    level: BoolArray
    off: BoolArray
    frozen: BoolArray
    live: BoolArray
    f_high: FloatArray


class Scratch(NamedTuple):
    """Buffers a step fills: ``R0`` (n, 3, 3) step-start attitude, ``angles`` (n, 3) its roll, pitch, yaw,
    ``dv`` (n, 3) and ``wind`` (n, 3), m/s; ``hits`` (n (n - 1) / 2, 2) the colliding pairs (i < j);
    ``below`` (n,) the drones that reached the floor, ``impact`` (n,) the live ones among them too fast."""

    R0: FloatArray
    angles: FloatArray
    dv: FloatArray
    wind: FloatArray
    hits: IntArray
    below: BoolArray
    impact: BoolArray


class Params(NamedTuple):
    """The step's constants (SI units): gusts, velocity PID, tick maps, saturations, plant, pairs."""

    gust_decay: float
    dt: float
    kp: FloatArray
    ki: FloatArray
    out_low: FloatArray
    out_high: FloatArray
    thrust_base: float
    gyro_coef: FloatArray
    squares: Stack
    demands: Stack
    mixer_t: FloatArray
    torque_limit: FloatArray
    cap: bool
    ticks: int
    i_low: FloatArray
    i_high: FloatArray
    inv_dt_mass: float
    inv_mass: float
    drag_dv: FloatArray
    gravity_dv: float
    wind_mean: FloatArray
    collide2: float
    rotor: float
    tan_cone: float
    downwash_gain: float
    downwash_dv: float
    cos_flip: float
    crash_speed: float


def params_struct(p: Params) -> Params:
    """``p`` as a numba structref with the same fields (compiled: a kernel's call then counts one reference for
    it, not one per array); ``p`` itself where numba does not compile."""
    struct: Params = _params_struct(p) if COMPILES else p
    return struct


if COMPILES:
    from numba.experimental import structref

    from cosim.core.jit import StructFields

    @structref.register
    class _ParamsType(StructFields):
        pass

    class _Params(structref.StructRefProxy):
        pass

    structref.define_proxy(_Params, _ParamsType, list(Params._fields))

    @jit
    def _params_struct(p: Params) -> Any:
        return _Params(*p)


# Indices into the stacks of :func:`sparse_rows`: the fast-state maps, then the demand (thrust, torque) maps.
STEP, FIRST, TICK, OFF, REST = 0, 1, 2, 3, 3  # rest[r] (r = 1 .. ticks) is entry REST + r
DEMANDS, DEMAND, REST_DEMANDS = 0, 1, 1  # rest_demands[r] is entry REST_DEMANDS + r


def sparse_rows(maps: list[FloatArray]) -> Stack:
    """Matrices (width, k_i) as padded row lists: columns (m, width, nnz), values (m, width, nnz), counts (m, width).

    Most entries of the tick maps are zero (the tick map has 189 of 37 x 37).
    """
    width = maps[0].shape[0]
    longest = max(int((m[r] != 0.0).sum()) for m in maps for r in range(width))
    cols = np.zeros((len(maps), width, longest), dtype=np.int64)
    values = np.zeros((len(maps), width, longest))
    counts = np.zeros((len(maps), width), dtype=np.int64)
    for i, m in enumerate(maps):
        for r in range(width):
            nz = np.flatnonzero(m[r])
            cols[i, r, :nz.size], values[i, r, :nz.size], counts[i, r] = nz, m[r, nz], nz.size
    return cols, values, counts
