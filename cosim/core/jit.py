"""Optional compilation of per-drone loops with numba.

Each kernel is written once, as plain Python that numba can compile. Without
numba, :data:`AVAILABLE` is False and :func:`jit` returns the plain function;
with numba, :func:`kernel` gives either the compiled function or the same
source run as plain Python (for debugging and coverage), its jitted callees
made plain too.
"""

from __future__ import annotations

import hashlib
import os
import time
import types
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import cache
from pathlib import Path
from typing import Any, TypeVar, cast

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]
try:
    import numba
except ImportError:  # pragma: no cover - depends on the environment
    numba = None  # type: ignore[assignment]

AVAILABLE = numba is not None
F = TypeVar("F", bound=Callable[..., Any])
_PLAIN: dict[Any, Any] = {}
KERNEL_SOURCES = ("core/jit.py", "core/state.py", "dynamics", "estimation", "firmware", "io/tally.py", "radio")
"""Where, in the package, the kernels and everything compiled into them are written.

numba checks a cached kernel only against its own file, but a kernel holds the
code of the kernels it calls: a change in any of these files makes every kernel
compile again (tests/test_jit.py checks that no kernel is written elsewhere).
Like numba's own stamp, it follows the files' text, not their times."""


def jit(fn: F) -> F:
    """Compile ``fn`` in nopython mode, cached on disk (so only the first run of an install pays for it)."""
    return _shared_cache(numba.njit(cache=True, nogil=True)(fn)) if numba is not None else fn


COMPILES = numba is not None and not numba.config.DISABLE_JIT  # type: ignore[attr-defined]
"""Whether :func:`jit` compiles (numba installed, ``NUMBA_DISABLE_JIT`` off): structrefs exist only then."""
if COMPILES:
    from numba.core import types as _types
    from numba.core.caching import FunctionCache
    from numba.core.registry import CPUDispatcher

    class _SharedCache(FunctionCache):
        """numba's disk cache of one kernel, safe for processes that fill it at once.

        numba saves by reading the index, taking the first free data file number, then
        writing the index and the data file (each atomically): two processes saving two
        types of one kernel at once could pair one's index entry with the other's data.
        Saves hold an exclusive lock on the cache folder, loads a shared one, so a load
        never reads an index entry whose data file is not written yet. An entry is
        stale when :data:`KERNEL_SOURCES` changed, not only the kernel's own file.
        """

        def __init__(self, py_func: Any) -> None:
            super().__init__(py_func)
            own = self._cache_file._source_stamp  # the kernel's file (a user's rule: theirs)
            self._cache_file._source_stamp = (own, kernel_sources_stamp())

        def load_overload(self, sig: Any, target_context: Any) -> Any:
            wait = _WAITS.pop(self._py_func, None)
            if wait is not None:
                wait()
            with _folder_lock(self._cache_path, exclusive=False):
                return super().load_overload(sig, target_context)

        def save_overload(self, sig: Any, data: Any) -> None:
            self._impl.locator.ensure_cache_path()
            with _folder_lock(self._cache_path, exclusive=True):
                super().save_overload(sig, data)

    @contextmanager
    def _folder_lock(folder: str, exclusive: bool) -> Iterator[None]:
        """An advisory lock on ``folder`` (POSIX ``flock``; none elsewhere, or if the folder does not exist)."""
        if fcntl is None or not os.path.isdir(folder):
            yield
            return
        fd = os.open(os.path.join(folder, "cosim-cache.lock"), os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
            yield
        finally:
            os.close(fd)  # releases the lock

    class _Unliteral(CPUDispatcher):
        """A dispatcher that types a call with its arguments' plain types (:func:`unliteral`)."""

        def get_call_template(self, args: Any, kws: Any) -> Any:
            plain = tuple(_types.unliteral(a) for a in args)
            return super().get_call_template(plain, {k: _types.unliteral(v) for k, v in kws.items()})

    class StructFields(_types.StructRef):
        """Base of cosim's structref types: a NamedTuple's fields, typed as their values (literals unliteral)."""

        def preprocess_fields(self, fields: Any) -> Any:
            return tuple((name, _types.unliteral(typ)) for name, typ in fields)


_WAITS: dict[Any, Callable[[], None]] = {}


@cache
def kernel_sources_stamp() -> str:
    """SHA-256 of the path and text of every file of :data:`KERNEL_SOURCES` (read once per process)."""
    root = Path(__file__).resolve().parents[1]
    files = sorted(f for entry in KERNEL_SOURCES
                   for f in ([root / entry] if entry.endswith(".py") else (root / entry).rglob("*.py")))
    digest = hashlib.sha256()
    for f in files:
        digest.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return digest.hexdigest()


def _shared_cache(kernel: Any) -> Any:
    """``kernel`` (a numba dispatcher, ``cache=True``) with its disk cache made :class:`_SharedCache`."""
    if COMPILES:
        kernel._cache = _SharedCache(kernel.py_func)
    return kernel


def wait_before_loading(kernel: Any, wait: Callable[[], None]) -> None:
    """Call ``wait()`` before the jitted ``kernel`` is next looked up in the disk cache (once).

    For a kernel another process is compiling into the cache (:mod:`cosim.core.compile_helper`).
    """
    _WAITS[kernel.py_func] = wait


def in_disk_cache(kernel: Any) -> bool:
    """Whether numba's disk cache holds a compilation of the jitted ``kernel`` (any types) for its current source."""
    try:
        return bool(kernel._cache._cache_file._load_index())
    except (AttributeError, OSError, EOFError, ValueError):  # numba's private layout changed, or an unreadable index
        return True


def internal(fn: F) -> F:
    """:func:`jit` for a kernel called only from compiled code: no Python entry is built (its compile is shorter).

    Only for kernels that no Python code calls, not even a caller's ``py_func`` (:func:`interpreted` replaces
    them by their ``py_func``): called from Python, the compiled function crashes the process.
    """
    if numba is None:
        return fn
    wrappers_off: dict[str, Any] = {"no_cpython_wrapper": True, "no_cfunc_wrapper": True}  # options numba's stubs omit
    return _shared_cache(numba.njit(cache=True, nogil=True, **wrappers_off)(fn))


def unliteral(fn: F) -> F:
    """Compile the jitted ``fn`` once per plain argument types: a constant argument does not specialise it.

    numba types a constant at a call site (``push(..., END, g, 0)``, ``_reslot(i, 1, False, s)``)
    as a literal and compiles the callee again for each literal; a kernel decorated with this
    compiles for the plain type (``int64``, ``bool``) and serves every constant from that one
    compilation. For helpers whose code does not depend on the constant's value.
    """
    if COMPILES and not isinstance(fn, _Unliteral):
        cast(Any, fn).__class__ = _Unliteral  # a CPUDispatcher subclass that only changes how a call is typed
    return fn


def kernel(fn: F, compiled: bool) -> F:
    """``fn`` compiled (as :func:`jit` made it) or, if not ``compiled``, its Python source (:func:`interpreted`)."""
    return fn if compiled else interpreted(fn)


def interpreted(fn: F) -> F:
    """The Python source of the jitted ``fn``, calling the Python source of every jitted function it names.

    Callees reached through a module attribute (``module.fn``) stay compiled.
    """
    py = getattr(fn, "py_func", fn)
    got = _PLAIN.get(py)
    if got is None:
        names = dict(py.__globals__)
        got = _PLAIN[py] = types.FunctionType(py.__code__, names, py.__name__, py.__defaults__, py.__closure__)
        for name in py.__code__.co_names:
            if hasattr(names.get(name), "py_func"):
                names[name] = interpreted(names[name])
    return cast(F, got)


class Bound:
    """``fn(*args)`` for the same argument objects at every call, numba's type dispatch done once.

    For kernels whose state travels in named tuples (numba types a named tuple of arrays
    element by element at every call, ~1 us per array): the tuples and their arrays must
    stay the very objects passed here (arrays are changed in place, never replaced).
    Compiled, the call goes straight to the compiled code for their types; else to the
    plain Python source (:func:`interpreted`).
    """

    def __init__(self, fn: Callable[..., Any], args: tuple[Any, ...], compiled: bool) -> None:
        self.args = args
        self._call: Callable[..., Any] = interpreted(fn)
        if compiled and numba is not None:
            signature = tuple(numba.typeof(a) for a in args)
            fn.compile(signature)  # type: ignore[attr-defined]
            self._call = fn.overloads[signature].entry_point  # type: ignore[attr-defined]

    def __call__(self) -> Any:
        return self._call(*self.args)


def load_machinery() -> None:
    """Pay numba's one-off start (~0.7 s: its code generator, the first kernel from the disk cache) now.

    The runner calls it before the result file exists, where a signal ends the
    process at once; else the first kernel call inside the run pays it, and a
    signal waits that long for the next safe point.
    """
    if numba is not None:
        _smallest_kernel(0.0)


@jit
def _smallest_kernel(x: float) -> float:
    return x


def code_name(compiled: bool) -> str:
    """How a result file names the code that ran a model part (the attrs ``*_code``)."""
    return "compiled (numba)" if compiled else "interpreted (python)"


def use_compiled(requested: bool | None) -> bool:
    """Whether to run the compiled kernels: ``None`` means when numba is installed.

    Raises
    ------
    ValueError
        If ``requested`` is True and numba is not installed.
    """
    if requested and not AVAILABLE:
        raise ValueError("compiled=True needs numba, which is not installed")
    return AVAILABLE if requested is None else bool(requested)


@contextmanager
def watch_compiles(started: Callable[[str], None], finished: Callable[[str, float], None]) -> Iterator[None]:
    """Report the kernels numba compiles inside the block (cache loads are not compiles).

    ``started(name)`` runs before each top-level compilation (of a kernel that
    the cache does not hold: the first run after an install, or after the kernel
    changed) and ``finished(name, cpu_s)`` after it, with the CPU seconds it
    took; the kernels it calls compile inside it and are not reported apart.
    ``name`` is ``module.function``. Without numba nothing is reported.
    """
    if numba is None:
        yield
        return
    from numba.core import event

    class Listener(event.Listener):
        depth = 0
        t0 = 0.0

        def on_start(self, ev: event.Event) -> None:
            if self.depth == 0:
                started(_kernel_name(ev))
                self.t0 = time.process_time()
            self.depth += 1

        def on_end(self, ev: event.Event) -> None:
            self.depth -= 1
            if self.depth == 0:
                finished(_kernel_name(ev), time.process_time() - self.t0)

    with event.install_listener("numba:compile", Listener()):
        yield


def _kernel_name(ev: Any) -> str:
    fn = ev.data["dispatcher"].py_func
    return f"{fn.__module__}.{fn.__qualname__}"
