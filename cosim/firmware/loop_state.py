"""The firmware's state as numba structrefs: what the compiled kernels take.

A compiled function takes a NamedTuple of arrays array by array: a call from
Python types and unboxes each one, and a call between kernels counts a
reference to each at entry and drops it at exit (46 for ``arm``'s
:class:`~cosim.firmware.state.Drones`, :class:`~cosim.firmware.state.Params` and
:class:`~cosim.firmware.slotted.Slots`). A structref is one object with one
reference count, so :func:`as_struct` gives the compiled kernels
:class:`~cosim.firmware.state.Drones` and :class:`~cosim.firmware.slotted.Slots`
with the same fields and the very same arrays, and :func:`loop_state` the swarm
loop's four in one (:func:`cosim.firmware.loop_kernels.run`). Both are built by
compiled functions cached on disk, so a fresh process compiles nothing. Where
numba does not compile (not installed, or ``NUMBA_DISABLE_JIT``) they are the
tuples themselves and a plain namespace.
"""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

from cosim.core.jit import COMPILES, jit
from cosim.firmware.slotted import Slots
from cosim.firmware.state import Drones

if TYPE_CHECKING:
    from cosim.firmware.loop_kernels import Loop
    from cosim.firmware.state import Params

FIELDS = ("loop", "drones", "params", "slots")
T = TypeVar("T", Drones, Slots)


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


def _same(state: Any) -> Any:
    return state


_pack = _namespace
_STRUCTS: dict[type, Callable[[Any], Any]] = {Drones: _same, Slots: _same}
if COMPILES:
    from numba.experimental import structref

    from cosim.core.jit import StructFields

    @structref.register
    class _StateType(StructFields):
        pass

    @structref.register
    class _DronesType(StructFields):
        pass

    @structref.register
    class _SlotsType(StructFields):
        pass

    class _State(structref.StructRefProxy):
        pass

    class _Drones(structref.StructRefProxy):
        pass

    class _Slots(structref.StructRefProxy):
        pass

    structref.define_proxy(_State, _StateType, list(FIELDS))
    structref.define_proxy(_Drones, _DronesType, list(Drones._fields))
    structref.define_proxy(_Slots, _SlotsType, list(Slots._fields))

    @jit
    def _structref(loop: Loop, drones: Drones, params: Params, slots: Slots) -> Any:
        return _State(loop, drones, params, slots)

    @jit
    def _drones_struct(d: Drones) -> Any:
        return _Drones(*d)

    @jit
    def _slots_struct(s: Slots) -> Any:
        return _Slots(*s)

    _pack = _structref
    _STRUCTS = {Drones: _drones_struct, Slots: _slots_struct}


def as_struct(state: T) -> T:
    """``state`` (:class:`~cosim.firmware.state.Drones` or :class:`~cosim.firmware.slotted.Slots`) as a structref.

    Same fields, the arrays shared, not copied (read only: the tuple's arrays are
    changed in place, never replaced).
    """
    struct: T = _STRUCTS[type(state)](state)
    return struct


def loop_state(loop: Loop, drones: Drones, params: Params, slots: Slots) -> LoopState:
    """The four as one object with fields ``loop``, ``drones``, ``params``, ``slots``.

    ``drones`` and ``slots`` as :func:`as_struct` gives them. The arrays are
    shared, not copied; a tuple that changes (a grown or refilled array) needs a new state.
    """
    state: LoopState = _pack(loop, drones, params, slots)
    return state
