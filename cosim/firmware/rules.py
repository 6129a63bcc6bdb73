"""Pluggable firmware rules: their kinds and signatures, the built-ins, a user's ``"package.module:function"``.

Four rule kinds take a user's function beside the built-in names. Each is
called with the receivers of one pulse, arrays in and arrays out (float64,
C-contiguous, ``m`` receivers), and must be jittable by numba in nopython mode
(plain NumPy and math on its arguments; cosim compiles a plain function itself):

``firmware.phase_response`` (built-in ``sine``)
    ``f(theta_i, theta_j, k) -> theta_new``, shapes (m,): the receivers'
    phases, the sender's phase as each reads it now, the coupling each applies
    (0 while a receiver does not couple), rad. The result is not wrapped.
``swarming.law`` (built-in ``swarmalator``)
    ``f(dx_m, dtheta, side, c) -> displacement``: sender minus receiver
    position (m, 2) in m, phase difference (m,), ``side`` (m,) +-1 for
    coincident pairs, ``c`` = (a, b, j, length_scale_m, min_distance_m) of
    ``[swarming]``; the displacement (m, 2) is in model units.
``firmware.desync_rule`` (built-ins ``midpoint``, ``slotted``)
    ``f(t_fire, t_prev, t_next, period_s, alpha) -> shift``, shapes (m,): a
    drone that fired at ``t_fire`` between pulses heard at ``t_prev`` and
    ``t_next`` advances its hidden phase by ``shift`` periods (the midpoint
    family: called at the first pulse after its own firing). ``slotted`` is a
    protocol with state of its own and has no user form.
``firmware.tx_schedule`` (built-ins ``primary_phase``, ``periodic_random``, ``dual_phase``)
    ``f(psi, theta, omega, tx_period_s) -> delay_s``, shapes (m,), read at one
    instant: the hidden phase (rad: 0 at each firing, the random start phase at
    switch-on, rising at ``2 pi / tx_period_s``), the primary phase (rad, mod
    2 pi), its rate (rad/s) and the transmit period (s); returns the delay from
    that instant to each drone's next transmission, s (>= 0, and > 0 at a firing
    or it would fire forever at one instant). The instant is the drone's last
    firing (or switch-on), theta as the pulses heard since moved it, and the rule
    is asked again whenever theta moves (a heard pulse, a frequency change): a
    re-arm that changes nothing keeps the time bit for bit, a delay already past
    fires at once. The firing bookkeeping is ``periodic_random``'s (psi back to
    0). The built-ins are protocol branches of :func:`cosim.firmware.kernels.arm`.

The kernels of :mod:`cosim.firmware.kernels` and :mod:`cosim.firmware.loop_kernels`
call the rules as module globals; :func:`cosim.firmware.bound.kernels_for`
compiles them again with a user's rules bound in (cached on disk per rule
set, keyed by the rules' source), so a user rule runs at the built-in's speed.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from cosim.core.jit import AVAILABLE as jit_available
from cosim.core.jit import jit
from cosim.firmware import coupling

Rule = Callable[..., Any]
_LOADED: dict[tuple[str, str], Rule] = {}


@dataclass(frozen=True)
class Kind:
    """One rule kind: its config key, the kernels' global, its built-ins and a trial call."""

    key: str
    global_name: str
    builtins: dict[str, Rule]
    trial: Callable[[], tuple[Any, ...]]
    shape: tuple[int, ...]
    nonnegative: bool = False  # the trial call's values must be >= 0


def _trial_phase() -> tuple[Any, ...]:
    return np.array([0.5, 3.0]), np.array([1.0, 2.5]), np.array([0.05, 0.0])


def _trial_law() -> tuple[Any, ...]:
    return np.array([[1.0, 0.5], [0.0, 0.0]]), np.array([0.3, -1.0]), np.array([1.0, -1.0]), \
        np.array([1.0, 3.0, 0.8, 0.5, 0.05])


def _trial_desync() -> tuple[Any, ...]:
    return np.array([0.05, 0.2]), np.array([0.0, 0.12]), np.array([0.1, 0.25]), np.array([0.1, 0.1]), 0.5


def _trial_schedule() -> tuple[Any, ...]:
    return np.array([0.0, 2.0]), np.array([0.5, 6.0]), np.array([6.28, 6.9]), np.array([0.1, 0.1])


KINDS = {kind.key: kind for kind in (
    Kind("firmware.phase_response", "phase_response", {"sine": coupling.sine_response}, _trial_phase, (2,)),
    Kind("swarming.law", "swarming_law", {"swarmalator": coupling.swarmalator_law}, _trial_law, (2, 2)),
    Kind("firmware.desync_rule", "desync_shift", {"midpoint": coupling.midpoint_shift}, _trial_desync, (2,)),
    Kind("firmware.tx_schedule", "tx_schedule", {}, _trial_schedule, (2,), nonnegative=True),
)}


def is_qualified(name: str) -> bool:
    """Whether ``name`` names a user's function (``package.module:function``) rather than a built-in."""
    return ":" in name


def load(key: str, name: str) -> Rule:
    """The compiled rule ``name`` of kind ``key``: a built-in, or ``package.module:function``, tried on small arrays.

    Raises
    ------
    ValueError
        If it cannot be imported, is not a function, does not compile or its trial call fails
        or returns the wrong shape or non-finite values; the message says which.
    """
    kind = KINDS[key]
    if name in kind.builtins:
        return kind.builtins[name]
    if (key, name) not in _LOADED:
        _LOADED[key, name] = _load_user(kind, name)
    return _LOADED[key, name]


def _load_user(kind: Kind, name: str) -> Rule:
    module_name, _, attr = name.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001 - whatever the import raised is the reason
        raise ValueError(f"cannot import {module_name!r}: {type(exc).__name__}: {exc}") from None
    fn = getattr(module, attr, None)
    if not callable(fn):
        raise ValueError(f"module {module_name!r} has no function {attr!r}")
    rule = fn if hasattr(fn, "py_func") or not jit_available else _compile(fn)
    try:
        out = rule(*kind.trial())
    except Exception as exc:  # noqa: BLE001 - a compile or run error of the user's code
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise ValueError(f"trial call on small arrays failed: {type(exc).__name__}: {first}") from None
    if not (isinstance(out, np.ndarray) and out.dtype == np.float64 and out.shape == kind.shape):
        got = f"{type(out).__name__} {getattr(out, 'dtype', '')} {getattr(out, 'shape', '')}".strip()
        raise ValueError(f"trial call must return a float64 array of shape {kind.shape}, got {got}")
    if not np.isfinite(out).all():
        raise ValueError(f"trial call returned non-finite values {out.tolist()}")
    if kind.nonnegative and (out < 0.0).any():
        raise ValueError(f"trial call must return values >= 0, got {out.tolist()}")
    return rule


def _compile(fn: Rule) -> Rule:
    """``fn`` compiled, cached on disk where its file allows (not for a notebook's function)."""
    try:
        return jit(fn)
    except RuntimeError:  # numba finds no place to cache it
        import numba

        return numba.njit(nogil=True)(fn)


def source_sha256(rule: Rule) -> str:
    """SHA-256 of the rule's source text (of the module if the function's own cannot be read)."""
    fn = getattr(rule, "py_func", rule)
    try:
        text = inspect.getsource(fn)
    except (OSError, TypeError):
        text = repr(fn.__code__.co_code)
    return hashlib.sha256(text.encode()).hexdigest()


def user_rules_of(config: dict[str, Any]) -> dict[str, dict[str, str]]:
    """The user-written rules a resolved config (``SimConfig.model_dump()``) names: key -> name, source hash."""
    names = {key: config.get(key.partition(".")[0], {}).get(key.partition(".")[2]) for key in KINDS}
    return {key: {"name": name, "source_sha256": source_sha256(load(key, name))}
            for key, name in names.items() if isinstance(name, str) and is_qualified(name)}


class RuleSet(NamedTuple):
    """The rules of one run, in the order of :data:`KINDS`: (name, compiled function).

    ``schedule`` is ``("", None)`` for a built-in schedule (a protocol branch, no rule).
    """

    phase_response: tuple[str, Rule]
    law: tuple[str, Rule]
    desync: tuple[str, Rule]
    schedule: tuple[str, Rule | None]


def rule_set(phase_response: str, law: str, desync_rule: str, tx_schedule: str) -> RuleSet:
    """Load the four rules (``slotted`` keeps the midpoint built-in as ``desync_shift``: its kernels ignore it)."""
    phase_response, law, desync_rule, tx_schedule = str(phase_response), str(law), str(desync_rule), str(tx_schedule)
    desync = "midpoint" if desync_rule == "slotted" else desync_rule
    schedule = (tx_schedule, load("firmware.tx_schedule", tx_schedule)) if is_qualified(tx_schedule) else ("", None)
    return RuleSet((phase_response, load("firmware.phase_response", phase_response)),
                   (law, load("swarming.law", law)), (desync_rule, load("firmware.desync_rule", desync)), schedule)
