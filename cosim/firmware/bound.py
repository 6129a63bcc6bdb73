"""The firmware's kernels compiled with a rule set bound in (:mod:`cosim.firmware.rules`).

The kernels call the rules through module globals (``phase_response``,
``swarming_law``, ``desync_shift``, ``tx_schedule``: :data:`cosim.firmware.rules.KINDS`).
For a rule set other than the built-ins, every kernel of :data:`RULE_CALLERS`
(those that call a rule, and those that call them) is compiled again from its
own source with the user's functions and the rebound kernels as those globals:
the rule is called directly (and may be inlined), as a built-in is.
"""

from __future__ import annotations

import hashlib
import types
from typing import NamedTuple

from cosim.core.jit import internal, jit
from cosim.firmware import kernels, loop_kernels
from cosim.firmware.rules import KINDS, Rule, RuleSet, source_sha256

RULE_CALLERS = ((kernels, "_couple"), (kernels, "_swarm"), (kernels, "_desync"), (kernels, "arm"),
                (kernels, "receive"), (loop_kernels, "_arm"), (loop_kernels, "run"))
"""The kernels compiled again per rule set, each after the kernels it calls."""
BUILTINS = ("sine", "swarmalator", "midpoint", "")


class Kernels(NamedTuple):
    """The kernels the firmware calls that reach a rule."""

    receive: Rule
    arm: Rule
    run: Rule


_KERNELS: dict[tuple[str, ...], Kernels] = {}


def kernels_for(rules: RuleSet) -> Kernels:
    """:func:`kernels.receive`, :func:`kernels.arm` and :func:`loop_kernels.run` with ``rules`` bound.

    The built-ins give the modules' own kernels; any other set gets them compiled
    again, named by a hash of the rules' names and sources (so numba's disk
    cache keeps one build per rule set, and an edited rule compiles anew).
    """
    names = tuple(name for name, _ in rules)
    if names == BUILTINS:
        return Kernels(kernels.receive, kernels.arm, loop_kernels.run)
    if names not in _KERNELS:
        tag = hashlib.sha256("".join(n + source_sha256(fn) for n, fn in rules if fn is not None).encode())
        globals_ = {kind.global_name: fn for kind, (_, fn) in zip(KINDS.values(), rules, strict=True)}
        rebound: dict[str, Rule] = {}
        for module, name in RULE_CALLERS:
            rebound[name] = _rebind(getattr(module, name), tag.hexdigest()[:16], {**globals_, **rebound})
        _KERNELS[names] = Kernels(rebound["receive"], rebound["arm"], rebound["run"])
    return _KERNELS[names]


def _rebind(kernel: Rule, tag: str, names: dict[str, Rule | None]) -> Rule:
    """``kernel``'s source compiled with ``names`` as its globals, under a qualified name ending in ``tag``."""
    fn = getattr(kernel, "py_func", kernel)
    scope = {**fn.__globals__, **names}
    new = types.FunctionType(fn.__code__, scope, fn.__name__, fn.__defaults__, fn.__closure__)
    new.__qualname__ = f"{fn.__qualname__}__{tag}"
    new.__module__, new.__doc__ = fn.__module__, fn.__doc__
    return internal(new) if getattr(kernel, "targetoptions", {}).get("no_cpython_wrapper") else jit(new)
