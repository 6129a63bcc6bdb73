"""The swarm loop's state as one argument: a numba structref of four NamedTuples of arrays.

:func:`cosim.firmware.loop_kernels.run` reads :class:`~cosim.firmware.loop_kernels.Loop`,
:class:`~cosim.firmware.state.Drones`, :class:`~cosim.firmware.state.Params` and
:class:`~cosim.firmware.slotted.Slots` (~60 arrays) through one :func:`loop_state`:
numba types and unboxes a structref as one object, where the tuples themselves
are typed and unboxed array by array at every call. The structref is built by a
compiled function cached on disk, so a fresh process loads it and compiles
nothing. Where numba does not compile (not installed, or ``NUMBA_DISABLE_JIT``)
the state is a plain namespace with the same fields.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import TYPE_CHECKING, Any, Protocol

from cosim.core.jit import AVAILABLE, jit

if TYPE_CHECKING:
    from cosim.firmware.loop_kernels import Loop
    from cosim.firmware.slotted import Slots
    from cosim.firmware.state import Drones, Params

FIELDS = ("loop", "drones", "params", "slots")


class LoopState(Protocol):
    """What :func:`loop_state` returns: its four arguments as fields (read only)."""

    @property
    def loop(self) -> Loop: ...
    @property
    def drones(self) -> Drones: ...
    @property
    def params(self) -> Params: ...
    @property
    def slots(self) -> Slots: ...


def _namespace(loop: Loop, drones: Drones, params: Params, slots: Slots) -> Any:
    return SimpleNamespace(loop=loop, drones=drones, params=params, slots=slots)


_pack = _namespace
if AVAILABLE:
    import numba

    if not numba.config.DISABLE_JIT:  # type: ignore[attr-defined]
        from numba.core import types
        from numba.experimental import structref

        @structref.register
        class _StateType(types.StructRef):
            def preprocess_fields(self, fields: Any) -> Any:
                return tuple((name, types.unliteral(typ)) for name, typ in fields)

        class _State(structref.StructRefProxy):
            pass

        structref.define_proxy(_State, _StateType, list(FIELDS))

        @jit
        def _structref(loop: Loop, drones: Drones, params: Params, slots: Slots) -> Any:
            return _State(loop, drones, params, slots)

        _pack = _structref


def loop_state(loop: Loop, drones: Drones, params: Params, slots: Slots) -> LoopState:
    """The four NamedTuples as one object with fields ``loop``, ``drones``, ``params``, ``slots``.

    The arrays are shared, not copied; a tuple that changes (a grown or refilled
    array) needs a new state.
    """
    state: LoopState = _pack(loop, drones, params, slots)
    return state
