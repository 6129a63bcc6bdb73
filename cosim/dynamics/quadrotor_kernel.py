"""The quadrotor step, written once: every drone's controller, plant and pair forces in one call.

:func:`step` does the whole step of :class:`~cosim.dynamics.quadrotor.QuadrotorDynamics`
drone by drone: the gusts (Ornstein-Uhlenbeck), the velocity PID, tilt and yaw errors,
the 500 Hz ticks with the firmware's saturations (products with the sparse tick maps row
by row, each column summed in row order as in the dense product), thrust, drag,
gravity, collisions and downwash between live drones, and the end of the step
(attitude turn, position, velocity), for every role (levelling, motors off,
frozen). Its state travels in four named tuples (:mod:`cosim.dynamics.quadrotor_state`).
The random draws stay in NumPy (the caller copies this step's rows in); ground contact
and flips are left to the caller. The reference is ``solve_ivp`` on the textbook plant
(``tests/test_quadrotor.py``).
"""

from __future__ import annotations

import math

import numpy as np

from cosim.core.jit import jit
from cosim.core.state import BoolArray, FloatArray
from cosim.dynamics.cells import Grid, ascending, neighbours, sort_into_cells
from cosim.dynamics.quadrotor_state import (
    DEMAND,
    DEMANDS,
    FIRST,
    OFF,
    REST,
    REST_DEMANDS,
    STEP,
    TICK,
    Inputs,
    Params,
    Scratch,
    Stack,
    Swarm,
)
from cosim.dynamics.rigid_body import LAYOUT
from cosim.estimation.filter_kernels import rotation_into

# Where the fast state's blocks start (cosim.dynamics.rigid_body.FastState): numba folds them in as constants.
E0, I_ATT0, OMEGA0, F0, PHI0 = LAYOUT.e.start, LAYOUT.i_att.start, LAYOUT.omega.start, LAYOUT.f.start, LAYOUT.phi.start
S0, IMPULSE, THRUST_SP, GYRO0, F_CMD0 = LAYOUT.s.start, LAYOUT.impulse.start, LAYOUT.thrust_sp.start, \
    LAYOUT.gyro.start, LAYOUT.f_cmd.start
N_INTEGRATORS = LAYOUT.integrators.stop - LAYOUT.integrators.start
JET_BAND_M = 1.0  # pairs: jets from up to this far above a drone are found among its cells, higher ones by height
CONTROLLER_STOP = LAYOUT.i_rate.stop  # errors, previous errors and integrators: what motors-off drones forget


@jit
def velocity_pid(v_sp: FloatArray, v_est: FloatArray, pid: FloatArray, yaw: float, p: Params, u: FloatArray) -> None:
    """One velocity-PID update of one drone (the firmware's ``velocityController``, 100 Hz) into ``u[:3]``.

    The world-frame PID output asks for a horizontal acceleration; in the heading's frame that
    is the roll ``sin(yaw) u_x - cos(yaw) u_y`` and pitch ``cos(yaw) u_x + sin(yaw) u_y`` (small
    angles), each limited to the tilt limit; the z output adds to the thrust base, within the
    thrust range. Like the firmware in velocity mode, the setpoint itself is not limited.
    ``v_sp``, ``v_est`` (3,) m/s; ``pid`` (6,) error and integral, updated in place.
    """
    for c in range(3):
        pid[c] = v_sp[c] - v_est[c]
        pid[3 + c] += p.dt * pid[c]
        u[c] = p.kp[c] * pid[c] + p.ki[c] * pid[3 + c]
    cy, sy = math.cos(yaw), math.cos(yaw - 0.5 * math.pi)
    ux, uy = u[0], u[1]
    u[0], u[1] = ux * sy - uy * cy, ux * cy + uy * sy
    u[2] += p.thrust_base
    for c in range(3):
        u[c] = min(max(u[c], p.out_low[c]), p.out_high[c])


@jit
def motor_commands(u: FloatArray, at: int, p: Params, f_high: float, f: FloatArray) -> None:
    """Motor commands ``f`` (4,), N, of one tick's demand ``u[at:at + 4]`` (thrust, torques), in place.

    The firmware's saturations in order: each torque to its int16 range, the mixer, then
    ``powerDistributionCap`` (``p.cap``: all four lowered by the excess of the highest over
    ``f_high``, then each raised to 0) or each motor clamped to [0, ``f_high``] on its own.
    """
    for a in range(3):
        u[at + 1 + a] = min(max(u[at + 1 + a], -p.torque_limit[a]), p.torque_limit[a])
    _mix(u, at, p.mixer_t, f)
    if p.cap:
        excess = max(max(max(f[0], f[1]), max(f[2], f[3])) - f_high, 0.0)
        for c in range(4):
            f[c] = max(f[c] - excess, 0.0)
    else:
        for c in range(4):
            f[c] = min(max(f[c], 0.0), f_high)


@jit
def _advance_ticks(z: FloatArray, p: Params, f_high: float, buf: FloatArray, u: FloatArray, f: FloatArray) -> None:
    """One step of ticks of one drone's fast state ``z`` (width,), in place, saturated as the firmware does.

    While nothing of the remaining ticks saturates, they are one product with a composed
    map; otherwise the ticks go one by one, saturated, until the rest is free. ``buf``,
    ``u`` and ``f`` are scratch of the width, of 4 ``ticks`` and of 4.
    """
    if _free(z, p.demands, DEMANDS, p.ticks, p, f_high, u, f):
        _times(z, p.squares, STEP, buf)
        return
    _times(z, p.squares, FIRST, buf)
    for left in range(p.ticks - 1, -1, -1):
        _product(z, p.demands, DEMAND, 4, u)
        motor_commands(u, 0, p, f_high, f)
        for c in range(4):
            z[F_CMD0 + c] = f[c]
        _times(z, p.squares, TICK, buf)
        if left and _free(z, p.demands, REST_DEMANDS + left, left, p, f_high, u, f):
            _times(z, p.squares, REST + left, buf)
            return


@jit
def _mix(u: np.ndarray, at: int, mixer_t: np.ndarray, f: np.ndarray) -> None:
    """Motor commands ``f`` (4,) of the demand ``u[at:at + 4]`` (thrust, torques): ``u @ mixer_t``."""
    for c in range(4):
        acc = 0.0
        for k in range(4):
            acc += u[at + k] * mixer_t[k, c]
        f[c] = acc


@jit
def _product(z: np.ndarray, stack: tuple[np.ndarray, np.ndarray, np.ndarray], m: int, k: int,
             out: np.ndarray) -> None:
    """``out[:k] = z @ A`` for the map ``m`` (k columns) of a :func:`sparse_rows` stack.

    Row by row, so the columns' sums are independent (fast) yet each is summed in
    row order, as a dot product would: the numbers are those of the dense
    column-by-column loop (zeros add nothing).
    """
    cols, values, counts = stack
    out[:k] = 0.0
    for r in range(z.shape[0]):
        zr = z[r]
        if zr != 0.0:
            for j in range(counts[m, r]):
                out[cols[m, r, j]] += zr * values[m, r, j]


@jit
def _free(z: FloatArray, stack: Stack, m: int, ticks: int, p: Params, f_high: float, u: FloatArray,
          f: FloatArray) -> bool:
    """Whether the demands ``z @ A`` (map ``m``, ``ticks`` of 4 columns) saturate nothing (``u``, ``f``: scratch)."""
    _product(z, stack, m, 4 * ticks, u)
    for t in range(ticks):
        for a in range(3):
            if abs(u[4 * t + 1 + a]) > p.torque_limit[a]:
                return False
        _mix(u, 4 * t, p.mixer_t, f)
        for c in range(4):
            if f[c] < 0.0 or f[c] > f_high:
                return False
    return True


@jit
def _times(z: np.ndarray, stack: tuple[np.ndarray, np.ndarray, np.ndarray], m: int, buf: np.ndarray) -> None:
    """``z = z @ A`` in place for the square map ``m`` of a stack (``buf``: scratch of z's length)."""
    _product(z, stack, m, z.shape[0], buf)
    z[:] = buf


@jit
def _control(sw: Swarm, inp: Inputs, sc: Scratch, p: Params) -> None:
    """The controlled part of the step: fills ``R0``, ``angles``, ``dv``; advances ``pid`` and ``z``.

    Frozen (absent) drones only advance their velocity PID; their ``dv`` is zero.
    """
    z, R0, dv = sw.z, sc.R0, sc.dv
    buf = np.empty(z.shape[1])
    u = np.empty(max(3, 4 * p.ticks))
    f = np.empty(4)
    for i in range(z.shape[0]):
        R = R0[i]
        rotation_into(sw.attitude[i], R)
        roll = math.atan2(R[2, 1], R[2, 2])
        pitch = math.atan2(-R[2, 0], math.hypot(R[2, 1], R[2, 2]))
        yaw = math.atan2(R[1, 0], R[0, 0])
        sc.angles[i, 0], sc.angles[i, 1], sc.angles[i, 2] = roll, pitch, yaw
        velocity_pid(inp.v_sp[i], inp.v_est[i], sw.pid[i], yaw, p, u)
        if inp.frozen[i]:
            dv[i, 0] = dv[i, 1] = dv[i, 2] = 0.0
            continue
        if inp.level[i]:
            u[0] = u[1] = 0.0
        if inp.off[i]:
            u[2] = 0.0
        zi = z[i]
        zi[E0], zi[E0 + 1] = u[0] - roll, u[1] - pitch
        e = (sw.yaw_sp_plus_pi[i] - yaw) % (2.0 * math.pi)
        zi[E0 + 2] = e - math.pi
        zi[THRUST_SP] = u[2]
        w0, w1, w2 = zi[OMEGA0], zi[OMEGA0 + 1], zi[OMEGA0 + 2]
        g = p.gyro_coef
        zi[GYRO0], zi[GYRO0 + 1], zi[GYRO0 + 2] = g[0] * w1 * w2, g[1] * w2 * w0, g[2] * w0 * w1
        for m in range(4):
            zi[F0 + m] += zi[F0 + m] * inp.motor_noise[i, m]
        if inp.off[i]:  # every tick's motor commands are zero: one product
            _times(zi, p.squares, OFF, buf)
        else:
            _advance_ticks(zi, p, inp.f_high[i], buf, u, f)
        for k in range(N_INTEGRATORS):
            zi[I_ATT0 + k] = min(max(zi[I_ATT0 + k], p.i_low[k]), p.i_high[k])
        impulse = zi[IMPULSE]
        bx = zi[S0 + 1] * p.inv_dt_mass * impulse
        by = -zi[S0] * p.inv_dt_mass * impulse
        bz = impulse * p.inv_mass
        for r in range(3):
            dv[i, r] = R[r, 0] * bx + R[r, 1] * by + R[r, 2] * bz + p.drag_dv[r] * (sc.wind[i, r] - sw.velocity[i, r])
        dv[i, 2] += p.gravity_dv


@jit
def pairs(position: np.ndarray, velocity: np.ndarray, z: np.ndarray, live: np.ndarray, dv: np.ndarray,
          margin: np.ndarray, hits: np.ndarray, dt: float, collide2: float, rotor: float, tan_cone: float,
          downwash_gain: float, downwash_dv: float) -> int:
    """Collisions and downwash between live drones: downwash into ``dv``; returns the number of colliding pairs.

    Drone j's jet fills a cone of radius ``R(dz) = rotor + dz tan_cone`` at ``dz`` below it; a
    drone inside it is pushed down by ``downwash_gain T_j (rotor / R(dz))^2`` (the jet's momentum
    flux spread over the cone's cross-section), times ``downwash_dv`` (dt / mass) as a velocity change.
    Each drone looks at the drones in the cells around its own (:mod:`cosim.dynamics.cells`, side
    three times the reach of collisions and of jets from up to ``JET_BAND_M`` above) and, for the
    jets, at the drones higher than that above it (by height order); each sum runs in ascending
    index. The pairwise geometry is skipped while no pair can have come within reach since it
    was last computed: the horizontal gap closes at most at twice the top speed, the jets' reach
    grows with ``tan_cone`` of that.

    ``margin`` (1,) is the lower bound on the gap to any reach (carried between
    steps); ``hits`` (n (n - 1) / 2, 2) receives the colliding pairs (i < j) in
    row-major order, as ``np.argwhere`` gives them.
    """
    n = position.shape[0]
    top_speed = 0.0
    z_low, z_high = math.inf, -math.inf
    for i in range(n):
        for k in range(3):
            top_speed = max(top_speed, abs(velocity[i, k]))
        z_low, z_high = min(z_low, position[i, 2]), max(z_high, position[i, 2])
    margin[0] -= 2.0 * (1.0 + tan_cone) * (top_speed * math.sqrt(3.0)) * dt
    if margin[0] > 0.0:
        return 0
    cone = rotor + max(z_high - z_low, 0.0) * tan_cone
    reach = max(cone if downwash_gain > 0.0 else 0.0, math.sqrt(collide2))
    band = min(cone, rotor + JET_BAND_M * tan_cone) if downwash_gain > 0.0 else 0.0
    grid = sort_into_cells(position[:, 0], position[:, 1], live, 3.0 * max(band, math.sqrt(collide2)))
    near = np.empty(n, dtype=np.int64)
    kept = np.empty(n, dtype=np.int64)
    # no pair outside the cells around a drone is within half their side; in 2 x 2 cells or fewer, none is outside
    near2 = math.inf if grid[3] <= 2 and grid[4] <= 2 else 0.25 * grid[2] * grid[2]
    count = 0
    for i in range(n):
        if not live[i]:
            continue
        k = 0
        for at in range(neighbours(i, grid, near)):
            j = near[at]
            dx, dy = position[j, 0] - position[i, 0], position[j, 1] - position[i, 1]
            dxy2 = dx * dx + dy * dy
            near2 = min(near2, dxy2)
            dz = position[j, 2] - position[i, 2]
            if j > i and dxy2 + dz * dz < collide2:
                kept[k] = j
                k += 1
        ascending(kept, k)
        for at in range(k):
            hits[count, 0], hits[count, 1] = i, kept[at]
            count += 1
    if downwash_gain > 0.0 and near2 < cone * cone:
        by_height = np.argsort(position[:, 2])
        heights = position[by_height, 2]
        for i in range(n):
            if live[i]:
                dv[i, 2] -= downwash_gain * _jets(i, position, z, live, grid, by_height, heights, near, kept, rotor,
                                                  tan_cone) * downwash_dv
    margin[0] = math.sqrt(near2) - reach
    return count


@jit
def _jets(i: int, position: FloatArray, z: FloatArray, live: BoolArray, grid: Grid, by_height: np.ndarray,
          heights: FloatArray, near: np.ndarray, kept: np.ndarray, rotor: float, tan_cone: float) -> float:
    """The sum of ``T_j (rotor / R(dz))^2`` over the live drones j whose jet cone holds drone ``i``, in ascending j.

    Those up to ``JET_BAND_M`` above i are among its cells' (``grid``), those higher among the last
    of ``by_height`` (the drones by height, ``heights`` theirs). ``near`` and ``kept`` (n,) are scratch.
    """
    k = 0
    for at in range(neighbours(i, grid, near)):
        j = near[at]
        dz = position[j, 2] - position[i, 2]
        if dz > 0.0 and dz <= JET_BAND_M and _in_jet(i, j, dz, position, rotor, tan_cone):
            kept[k] = j
            k += 1
    for at in range(np.searchsorted(heights, position[i, 2] + 0.5 * JET_BAND_M), heights.shape[0]):
        j = by_height[at]
        dz = position[j, 2] - position[i, 2]
        if live[j] and dz > JET_BAND_M and _in_jet(i, j, dz, position, rotor, tan_cone):
            kept[k] = j
            k += 1
    ascending(kept, k)
    acc = 0.0
    for at in range(k):
        j = kept[at]
        radius = rotor + (position[j, 2] - position[i, 2]) * tan_cone
        acc += (rotor / radius) ** 2 * (z[j, F0] + z[j, F0 + 1] + z[j, F0 + 2] + z[j, F0 + 3])
    return acc


@jit
def _in_jet(i: int, j: int, dz: float, position: FloatArray, rotor: float, tan_cone: float) -> bool:
    """Whether drone i is in the jet cone of drone j, ``dz`` (> 0) above it."""
    dx, dy = position[j, 0] - position[i, 0], position[j, 1] - position[i, 1]
    radius = rotor + dz * tan_cone
    return dx * dx + dy * dy < radius * radius


@jit
def step(sw: Swarm, inp: Inputs, sc: Scratch, p: Params) -> tuple[int, bool, bool]:
    """One whole step of every drone, in place.

    The gusts (Ornstein-Uhlenbeck, ``gust = decay gust + kick``), the controlled part
    (:func:`_control`), the pairs (:func:`pairs`), motors-off drones forgetting their
    controller state, and the end of the step (:func:`_integrate`).

    Returns
    -------
    The number of colliding pairs (in ``sc.hits``); whether a drone that is not crashed (live or
    frozen) reached the floor (:func:`_floor` marks them in ``sc.below``, the live ones that hit it
    too fast in ``sc.impact``); whether any live drone started the step tilted past ``acos(p.cos_flip)``.
    """
    n = sw.z.shape[0]
    for i in range(n):
        for k in range(3):
            sw.gust[i, k] = sw.gust[i, k] * p.gust_decay + inp.kick[i, k]
            sc.wind[i, k] = p.wind_mean[k] + sw.gust[i, k]
    _control(sw, inp, sc, p)
    count = 0
    if n > 1:
        count = pairs(sw.position, sw.velocity, sw.z, inp.live, sc.dv, sw.margin, sc.hits, p.dt, p.collide2, p.rotor,
                      p.tan_cone, p.downwash_gain, p.downwash_dv)
    for i in range(n):
        if inp.off[i]:
            sw.z[i, :CONTROLLER_STOP] = 0.0
            sw.pid[i, :] = 0.0
    _integrate(sw, inp.frozen, sc.dv, p.dt)
    flipped = False
    for i in range(n):
        flipped = flipped or (inp.live[i] and sc.R0[i, 2, 2] < p.cos_flip)
    return count, _floor(sw, inp, sc, p.crash_speed), flipped


@jit
def _floor(sw: Swarm, inp: Inputs, sc: Scratch, crash_speed: float) -> bool:
    """The floor stops whatever reached it (position on it, velocity and body rates zero), in place.

    Marks those drones in ``sc.below`` and the live ones among them faster down than
    ``crash_speed`` (m/s) in ``sc.impact``; returns whether any of them is live or frozen (the
    caller then levels the upright ones, crashes the impacts and lands the landing ones).
    """
    z = sw.z
    uncrashed = False
    for i in range(z.shape[0]):
        sc.below[i] = sw.position[i, 2] < 0.0
        sc.impact[i] = sc.below[i] and inp.live[i] and -sw.velocity[i, 2] > crash_speed
        if sc.below[i]:
            uncrashed = uncrashed or inp.live[i] or inp.frozen[i]
            sw.position[i, 2] = 0.0
            for k in range(3):
                sw.velocity[i, k] = 0.0
                sw.body_rate[i, k] = 0.0
                z[i, OMEGA0 + k] = 0.0
    return uncrashed


@jit
def _integrate(sw: Swarm, frozen: BoolArray, dv: FloatArray, dt: float) -> None:
    """End of the step, in place: turn the attitude by the step's ``phi`` (``q + q (x) (0, phi) / 2``,
    renormalised; not the frozen drones), then position and velocity; the body rates from ``z``."""
    q, z = sw.attitude, sw.z
    for i in range(q.shape[0]):
        if not frozen[i]:
            w, x, y, zq = q[i, 0], q[i, 1], q[i, 2], q[i, 3]
            px, py, pz = z[i, PHI0], z[i, PHI0 + 1], z[i, PHI0 + 2]
            a = w - 0.5 * (x * px + y * py + zq * pz)
            b = x + 0.5 * (w * px + y * pz - zq * py)
            c = y + 0.5 * (w * py + zq * px - x * pz)
            d = zq + 0.5 * (w * pz + x * py - y * px)
            norm = math.sqrt(a * a + b * b + c * c + d * d)
            q[i, 0], q[i, 1], q[i, 2], q[i, 3] = a / norm, b / norm, c / norm, d / norm
        for k in range(3):
            sw.acceleration[i, k] = dv[i, k] * (1.0 / dt)
            sw.position[i, k] += dt * (sw.velocity[i, k] + 0.5 * dv[i, k])
            sw.velocity[i, k] += dv[i, k]
            sw.body_rate[i, k] = z[i, OMEGA0 + k]
