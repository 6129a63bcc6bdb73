"""``jit.watch_compiles``: what the first run's compile notice is built on."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.core import jit

numba = pytest.importorskip("numba")


def test_watch_compiles_reports_a_compilation_once_with_its_name_and_not_a_second_call() -> None:
    @numba.njit  # not cached: it compiles in this process whatever the disk holds
    def double(x: np.ndarray) -> np.ndarray:
        return 2.0 * x

    started: list[str] = []
    finished: list[tuple[str, float]] = []
    with jit.watch_compiles(started.append, lambda name, s: finished.append((name, s))):
        assert double(np.ones(3)).tolist() == [2.0, 2.0, 2.0]
        double(np.zeros(2))  # same types: no new compilation
    name = f"{double.py_func.__module__}.{double.py_func.__qualname__}"
    assert name.endswith("<locals>.double")
    assert started == [name]
    assert [n for n, _ in finished] == [name] and finished[0][1] > 0.0
    double(np.ones(2, dtype=np.int64))  # outside the block: nothing reported
    assert len(started) == 1 and len(finished) == 1


def test_unliteral_compiles_a_helper_once_for_every_constant_a_caller_passes() -> None:
    def add(x: int, k: int) -> int:
        return x + k

    plain, once = numba.njit(add), jit.unliteral(numba.njit(add))

    def callers(helper):  # two call sites with different constants: numba types each as its own literal
        return numba.njit(lambda x: helper(x, 1) + helper(x, 2))

    assert callers(plain)(10) == callers(once)(10) == 23
    assert len(plain.signatures) == 2
    assert once.signatures == [(numba.int64, numba.int64)]
    assert once(4, 5) == 9  # called from Python: the same compilation
    assert len(once.signatures) == 1
