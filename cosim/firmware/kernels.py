"""The firmware's pulse handling, written once: arm, fire, send, receive, smoothing, setpoints.

The per-event path (:class:`cosim.firmware.app.SwarmFirmware`: SimPy timers
and frame ends) and the swarm loop (:mod:`cosim.firmware.loop_kernels`) call
these same kernels; an interpreted run calls their ``py_func``. State is typed
(:class:`~cosim.firmware.state.Drones`, :class:`~cosim.firmware.state.Params`,
:class:`~cosim.firmware.slotted.Slots`). The pluggable rules are the module
globals ``phase_response``, ``swarming_law``, ``desync_shift`` (the built-ins
of :mod:`cosim.firmware.coupling`) and ``tx_schedule`` (None: the built-in
schedules are branches of :func:`arm`, and numba prunes the user's branch);
:mod:`cosim.firmware.bound` compiles their callers again with a user's rules
bound in their place. The slotted desync protocol is bound the same way
(``slotted_fire``, ``slotted_hear``: None here, so a run of another rule never
compiles it).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from cosim.core.jit import jit
from cosim.firmware.coupling import midpoint_shift, sine_response, swarmalator_law
from cosim.firmware.rules import Rule
from cosim.firmware.slotted import Slots
from cosim.firmware.state import HIDDEN_DESYNC, PRIMARY, SLOTTED, USER, Drones, Params

TWO_PI = 2.0 * math.pi
phase_response = sine_response
swarming_law = swarmalator_law
desync_shift = midpoint_shift
tx_schedule: Rule | None = None
slotted_fire: Rule | None = None
slotted_hear: Rule | None = None
UNBOUND_SLOTTED = "the slotted rule's kernels are not bound in (cosim.firmware.bound.kernels_for)"


@jit
def limit(vx: float, vy: float, limit_norm: float) -> tuple[float, float]:
    """Scale (vx, vy) down to norm ``limit_norm`` if it is longer."""
    if vx * vx + vy * vy <= limit_norm * limit_norm:
        return vx, vy
    scale = min(1.0, limit_norm / max(math.sqrt(vx * vx + vy * vy), 1e-300))
    return vx * scale, vy * scale


@jit
def smooth(i: int, x0: float, x1: float, d: Drones, p: Params) -> None:
    """Drone i's smoother takes displacement (x0, x1).

    ``none`` passes it through; ``exponential`` is ``alpha X[n] + (1 - alpha) Xhat[n-1]``,
    started at the first sample; ``moving_average`` is the mean of the last
    ``window`` displacements (fewer until the window fills).
    """
    v, gain, count = d.smoothed, d.smooth_gain, d.smooth_count
    if p.smoothing == 0:
        v[i, 0], v[i, 1] = x0, x1
    elif p.smoothing == 1:
        v[i, 0] += gain[i] * (x0 - v[i, 0])
        v[i, 1] += gain[i] * (x1 - v[i, 1])
        gain[i] = p.smoothing_alpha
    else:
        ring, window = d.smooth_ring, p.window
        slot = count[i] % window
        ring[i, slot, 0], ring[i, slot, 1] = x0, x1
        filled = min(count[i] + 1, window)
        s0 = 0.0
        s1 = 0.0
        for k in range(window):
            s0 += ring[i, k, 0]
            s1 += ring[i, k, 1]
        v[i, 0], v[i, 1] = s0 / filled, s1 / filled
    count[i] += 1


@jit
def setpoint(i: int, x0: float, x1: float, d: Drones, p: Params) -> None:
    """Drone i's setpoint from its smoothed displacement; (x0, x1) is its own position estimate, m.

    velocity: gain times the displacement, within ``max_speed_m_s``; position: the
    carrot moves by the gained displacement, kept within ``max_lead_m`` of the
    drone; position_step: the carrot is the drone plus the gained displacement.
    """
    v, carrot, velocity = d.smoothed, d.carrot_xy, d.velocity_xy
    if p.setpoint == 0:
        velocity[i, 0], velocity[i, 1] = limit(
            p.velocity_step * v[i, 0], p.velocity_step * v[i, 1], p.max_speed_m_s)
    elif p.setpoint == 1:
        lx, ly = limit(carrot[i, 0] - x0 + p.position_step * v[i, 0],
                       carrot[i, 1] - x1 + p.position_step * v[i, 1], p.max_lead_m)
        carrot[i, 0], carrot[i, 1] = x0 + lx, x1 + ly
    else:
        lx, ly = limit(p.position_step * v[i, 0], p.position_step * v[i, 1], p.max_lead_m)
        carrot[i, 0], carrot[i, 1] = x0 + lx, x1 + ly


@jit
def own_pulse(a: int, est: NDArray[np.float64], d: Drones, p: Params) -> None:
    """Drone a's own slot as a zero displacement (``swarming.count_own_pulse``)."""
    smooth(a, 0.0, 0.0, d, p)
    setpoint(a, est[a, 0], est[a, 1], d, p)


@jit
def arm(a: int, t: float, d: Drones, p: Params, s: Slots) -> float:
    """Drone a's next transmission: a new token (older timers become stale); returns the delay from ``t``, s (>= 0).

    primary_phase fires when theta wraps, the other schedules when psi wraps; the
    slotted rule sets psi so that it wraps at the rule's next firing; a user's
    schedule (:mod:`cosim.firmware.rules`) reads the phases at psi's reference
    time (the last firing or switch-on), so a re-arm that changes nothing keeps its time.
    """
    d.token[a] += 1
    psi0, psi_t, tx_period = d.psi0, d.psi_t, d.tx_period
    if p.schedule == SLOTTED:
        delay = s.next_fire[a] - t
        psi0[a], psi_t[a] = TWO_PI - TWO_PI / tx_period[a] * delay, t
    elif p.schedule == PRIMARY:
        delay = (TWO_PI - d.theta0[a]) / d.omega[a] - (t - d.theta_t[a])
    elif p.schedule == USER and tx_schedule is not None:
        ref, w = psi_t[a], d.omega[a]
        psi, theta, omega, period = np.empty(1), np.empty(1), np.empty(1), np.empty(1)
        psi[0], omega[0], period[0] = psi0[a], w, tx_period[a]
        theta[0] = (d.theta0[a] + w * (ref - d.theta_t[a])) % TWO_PI
        delay_s = tx_schedule(psi, theta, omega, period)[0]
        due = ref + delay_s
        if not delay_s >= 0.0 or (due == ref and d.last_fire[a] == ref):  # NaN, negative, or at its own firing
            raise ValueError("firmware.tx_schedule must return a delay >= 0 s, and > 0 s at a firing")
        delay = due - t  # t + delay is due exactly (0 <= t <= due), however often it is re-armed
    else:
        delay = (TWO_PI - psi0[a]) / (TWO_PI / tx_period[a]) - (t - psi_t[a])
    if 0.0 > delay:
        delay = 0.0
    return delay


@jit
def fire(a: int, t: float, u: float, d: Drones, p: Params, s: Slots) -> bool:
    """Drone a's live timer is due at ``t``: the phase bookkeeping; False if it re-slotted instead of sending.

    ``u``: a uniform draw in [0, 1) for the midpoint family's post-fire delay
    ``U(0, desync_dither_fraction x slot)`` (read only under that rule): two drones
    that fire together never hear each other, so only the difference of their
    delays can separate them.
    """
    if p.schedule == SLOTTED:
        if slotted_fire is not None:
            return slotted_fire(a, t, s)
        raise ValueError(UNBOUND_SLOTTED)
    if p.schedule == PRIMARY:
        theta_t = d.theta_t
        d.theta0[a] += d.omega[a] * (t - theta_t[a]) - TWO_PI
        theta_t[a] = t
        return True
    last_fire, psi0 = d.last_fire, d.psi0
    d.prev_fire[a], last_fire[a] = last_fire[a], t
    d.psi_t[a] = t
    psi0[a] = 0.0
    if p.schedule == HIDDEN_DESYNC:
        d.prev_heard[a] = d.last_heard[a]
        d.awaiting_next[a] = True
        delay = (p.dither_fraction * d.slot_s[a]) * u
        psi0[a] = -TWO_PI * delay / d.tx_period[a]
    return True


@jit
def pulse_phase(a: int, t: float, d: Drones) -> float:
    """Drone a's primary phase at ``t``, as its pulse carries it (before quantisation), rad."""
    return d.theta0[a] + d.omega[a] * (t - d.theta_t[a])


@jit
def _couple(idx: NDArray[np.int64], t: float, t_sent: float, theta_j: float, d: Drones,
            p: Params) -> NDArray[np.float64]:
    """The phase response of receivers ``idx``; returns each one's ``theta_j - theta_i`` before it, rad."""
    # tuple fields bound once: reading one inside a loop costs a reference count per access
    theta0, theta_t, omega, swarm_from = d.theta0, d.theta_t, d.omega, d.swarm_from
    m = idx.size
    theta_i, theta_s, k = np.empty(m), np.empty(m), np.empty(m)
    for r in range(m):
        i = idx[r]
        w = omega[i]
        theta_i[r] = theta0[i] + w * (t - theta_t[i])
        theta_s[r] = theta_j + w * (t - t_sent)
        k[r] = p.coupling_k if not p.couple_when_swarming or swarm_from[i] <= t else 0.0
    new = phase_response(theta_i, theta_s, k)
    wrap = p.schedule != PRIMARY
    for r in range(m):
        i = idx[r]
        theta0[i] = new[r] % TWO_PI if wrap else new[r]
        theta_t[i] = t
        theta_s[r] -= theta_i[r]
    return theta_s


@jit
def _swarm(idx: NDArray[np.int64], dtheta: NDArray[np.float64], t: float, x_j: float, y_j: float, sender: int,
           est: NDArray[np.float64], d: Drones, p: Params) -> None:
    """The swarming law, smoothing and setpoint of the receivers ``idx`` that swarm by ``t``."""
    swarm_from = d.swarm_from
    rows = np.empty(idx.size, dtype=np.int64)
    m = 0
    for r in range(idx.size):
        if swarm_from[idx[r]] <= t:
            rows[m] = r
            m += 1
    if m == 0:
        return
    dx, dth, side = np.empty((m, 2)), np.empty(m), np.empty(m)
    for q in range(m):
        i = idx[rows[q]]
        dx[q, 0], dx[q, 1] = x_j - est[i, 0], y_j - est[i, 1]
        dth[q] = dtheta[rows[q]]
        side[q] = 1.0 if i < sender else -1.0
    disp = swarming_law(dx, dth, side, p.law)
    for q in range(m):
        i = idx[rows[q]]
        smooth(i, disp[q, 0], disp[q, 1], d, p)
        setpoint(i, est[i, 0], est[i, 1], d, p)


@jit
def _desync(idx: NDArray[np.int64], t: float, t_sent: float, d: Drones, p: Params,
            rearm: NDArray[np.int64]) -> int:
    """The midpoint family: the first pulse after its own firing moves a drone's hidden phase; returns rearms."""
    last_heard, awaiting, prev_heard, prev_fire = d.last_heard, d.awaiting_next, d.prev_heard, d.prev_fire
    tx_period, psi0, psi_t = d.tx_period, d.psi0, d.psi_t
    m = 0
    for r in range(idx.size):
        i = idx[r]
        last_heard[i] = t_sent
        if awaiting[i]:
            awaiting[i] = False
            if prev_heard[i] > prev_fire[i]:
                rearm[m] = i
                m += 1
    if m == 0:
        return 0
    t_fire, t_prev, t_next, period = np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    last_fire = d.last_fire
    for r in range(m):
        i = rearm[r]
        t_fire[r], t_prev[r], t_next[r], period[r] = last_fire[i], prev_heard[i], t_sent, tx_period[i]
    shift = desync_shift(t_fire, t_prev, t_next, period, p.desync_alpha)
    slot_s = d.slot_s
    for r in range(m):
        i = rearm[r]
        psi0[i] += TWO_PI / tx_period[i] * (t - psi_t[i]) + TWO_PI * shift[r]
        psi_t[i] = t
        slot_s[i] = 0.5 * (t_sent - prev_heard[i])
    return m


@jit
def receive(idx: NDArray[np.int64], t: float, t_sent: float, theta_j: float, x_j: float, y_j: float, sender: int,
            pred: int, est: NDArray[np.float64], d: Drones, p: Params, s: Slots,
            rearm: NDArray[np.int64]) -> tuple[int, int]:
    """Receivers ``idx`` (ascending) decode a pulse sent at ``t_sent``: phase ``theta_j``, from (x_j, y_j).

    The phase response, swarming (law, smoothing, setpoint) and the desync rule,
    in place. ``est`` (n, 3): the drones' own position estimates, m. Writes the
    drones whose timer must be rearmed to ``rearm[:count]`` in ascending order;
    returns ``(count, re-slots of the slotted rule)``.
    """
    last_sender = d.last_sender
    for r in range(idx.size):
        last_sender[idx[r]] = sender
    dtheta = _couple(idx, t, t_sent, theta_j, d, p)
    _swarm(idx, dtheta, t, x_j, y_j, sender, est, d, p)
    if p.schedule == PRIMARY or p.schedule == USER:  # theta moved, and theta times (or may time) the transmissions
        for r in range(idx.size):
            rearm[r] = idx[r]
        return idx.size, 0
    if p.schedule == HIDDEN_DESYNC:
        return _desync(idx, t, t_sent, d, p, rearm), 0
    if p.schedule == SLOTTED:
        if slotted_hear is not None:
            return slotted_hear(idx, sender, t_sent, pred, t, s, rearm)
        raise ValueError(UNBOUND_SLOTTED)
    return 0, 0
