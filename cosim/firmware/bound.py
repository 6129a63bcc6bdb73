"""The firmware's kernels compiled with a rule set bound in (:mod:`cosim.firmware.rules`).

The kernels call the rules through module globals (``phase_response``,
``swarming_law``, ``desync_shift``, ``tx_schedule``: :data:`cosim.firmware.rules.KINDS`),
and the slotted protocol through ``slotted_fire`` and ``slotted_hear`` (None in
the modules). For a rule set that differs from the modules' globals, each kernel
of :data:`RULE_CALLERS` that names a changed global or a kernel compiled again
is itself compiled again from its own source with those globals: the rule is
called directly (and may be inlined), as a built-in is, and a run compiles only
the rules it uses.
"""

from __future__ import annotations

import hashlib
import types
from typing import NamedTuple

from cosim.core.jit import internal, jit
from cosim.firmware import kernels, loop_kernels, slotted
from cosim.firmware.rules import KINDS, Rule, RuleSet, source_sha256

RULE_CALLERS = ((kernels, "_couple"), (kernels, "_swarm"), (kernels, "_desync"), (kernels, "arm"),
                (kernels, "fire"), (kernels, "receive"), (loop_kernels, "_arm"), (loop_kernels, "run"))
"""The kernels that may be compiled again per rule set, each after the kernels it calls."""
SLOTTED_PROTOCOL: dict[str, Rule | None] = {"slotted_fire": slotted.fire, "slotted_hear": slotted.hear}
"""The globals that bind the slotted desync rule (a protocol with state of its own, no user form)."""


class Kernels(NamedTuple):
    """The kernels the firmware calls that reach a rule."""

    receive: Rule
    arm: Rule
    fire: Rule
    run: Rule


_KERNELS: dict[tuple[str, ...], Kernels] = {}


def kernels_for(rules: RuleSet) -> Kernels:
    """:func:`kernels.receive`, :func:`kernels.arm`, :func:`kernels.fire` and :func:`loop_kernels.run` for ``rules``.

    A set the modules' globals already hold gives the modules' own kernels;
    any other gets those that reach a difference compiled again, named by a
    hash of the rules' names and sources (so numba's disk cache keeps one build
    per rule set, and an edited rule compiles anew).
    """
    names = tuple(name for name, _ in rules)
    if names not in _KERNELS:
        changed = {name: fn for name, fn in _globals(rules).items() if getattr(kernels, name) is not fn}
        tag = hashlib.sha256("".join(n + source_sha256(fn) for n, fn in rules if fn is not None).encode())
        built = {name: getattr(module, name) for module, name in RULE_CALLERS}
        for module, name in RULE_CALLERS:
            kernel = getattr(module, name)
            if changed.keys() & set(getattr(kernel, "py_func", kernel).__code__.co_names):
                changed[name] = built[name] = _rebind(kernel, tag.hexdigest()[:16], changed)
        _KERNELS[names] = Kernels(built["receive"], built["arm"], built["fire"], built["run"])
    return _KERNELS[names]


def _globals(rules: RuleSet) -> dict[str, Rule | None]:
    """The kernels' globals that bind ``rules``: one per rule kind, and the slotted protocol's if it is chosen."""
    names: dict[str, Rule | None] = {kind.global_name: fn for kind, (_, fn) in zip(KINDS.values(), rules, strict=True)}
    return names | SLOTTED_PROTOCOL if rules.desync[0] == "slotted" else names


def _rebind(kernel: Rule, tag: str, names: dict[str, Rule | None]) -> Rule:
    """``kernel``'s source compiled with ``names`` as its globals, under a qualified name ending in ``tag``."""
    fn = getattr(kernel, "py_func", kernel)
    scope = {**fn.__globals__, **names}
    new = types.FunctionType(fn.__code__, scope, fn.__name__, fn.__defaults__, fn.__closure__)
    new.__qualname__ = f"{fn.__qualname__}__{tag}"
    new.__module__, new.__doc__ = fn.__module__, fn.__doc__
    return internal(new) if getattr(kernel, "targetoptions", {}).get("no_cpython_wrapper") else jit(new)
