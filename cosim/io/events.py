"""The ``events`` group of a result file: scenario and firmware events, one row each.

:class:`EventLog` buffers them (rare, so plain lists) and appends a block at a
time; it is used only by :class:`cosim.io.recorder.Recorder`.
"""

from __future__ import annotations

import h5py
import numpy as np

from cosim.io.layout import STR, append, make_scale, str_array, var_maker, write_attr


class EventLog:
    """Buffers and datasets of the ``events`` group (rare, so plain lists)."""

    def __init__(self, f: h5py.File, agent_ids: tuple[str, ...], rows: int) -> None:
        g = f.create_group("events", track_order=True)
        self.agent_ids, self.rows = agent_ids, rows
        self.scale = make_scale(g, "event", dtype="i8", unlimited=True, chunk=min(rows, 256))
        write_attr(self.scale, "long_name", "event index, in order of logging")
        var = var_maker(g, self.scale, min(rows, 256))
        self.dsets = {
            "time": var("time", "f8", "s", "event time"),
            "agent": var("agent", STR, None, "agent id, empty for swarm-wide events"),
            "kind": var("kind", STR, None, "event kind"),
            "detail": var("detail", STR, None, "free-form detail"),
        }
        self.time: list[float] = []
        self.agent: list[str] = []
        self.kind: list[str] = []
        self.detail: list[str] = []
        self.written = 0

    def add(self, t: float, agent: int, kind: str, detail: str) -> bool:
        """Buffer one event; return True if a block was written."""
        if not -1 <= agent < len(self.agent_ids):
            raise ValueError(f"event agent must be -1 or 0..{len(self.agent_ids) - 1}, got {agent!r}")
        if not isinstance(kind, str) or not kind or not isinstance(detail, str):
            raise ValueError(f"event kind must be a non-empty str, detail a str; got {kind!r}, {detail!r}")
        self.time.append(float(t))
        self.agent.append(self.agent_ids[agent] if agent >= 0 else "")
        self.kind.append(kind)
        self.detail.append(detail)
        if len(self.time) < self.rows:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Append the buffered events."""
        k, n0 = len(self.time), self.written
        if k == 0:
            return
        blocks = [
            (self.scale, np.arange(n0, n0 + k)),
            (self.dsets["time"], np.asarray(self.time)),
            *((self.dsets[n], str_array(getattr(self, n))) for n in ("agent", "kind", "detail")),
        ]
        append(blocks, n0)
        self.written = n0 + k
        for buf in (self.time, self.agent, self.kind, self.detail):
            buf.clear()
