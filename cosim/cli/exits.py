"""The documented process exit codes of every ``cosim`` command.

0 success; 1 the simulation failed or stopped on a non-finite state (the ``.part`` is kept, marked failed); 2 usage
error; 3 invalid config (nothing written); 4 output problem (exists without
--force, directory not creatable or not writable: found before simulating;
a failed write during the run, e.g. disk full: the ``.part`` is kept); 5 not
a usable result file (missing, directory, empty, not HDF5, truncated or
damaged, foreign, other schema, incomplete, ``.part``); 6 ``replay`` refused
an unsafe plan (nothing sent); 7 a flight was aborted (every flying drone
landed first); 8 an optional extra is missing (cflib for ``replay``: ``pip install
'cosim[hw]'``; dask.distributed for ``sweep``: ``pip install -e '.[sweep]'``); 130
interrupted by Ctrl-C and 143 by SIGTERM (the ``.part`` is kept, marked
interrupted; a flight lands first).
"""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    """Documented process exit codes."""

    OK = 0
    RUN_FAILED = 1
    USAGE = 2
    CONFIG = 3
    OUTPUT = 4
    BAD_RESULT = 5
    PLAN_REFUSED = 6
    FLIGHT_ABORTED = 7
    MISSING_EXTRA = 8
    INTERRUPTED = 130
    TERMINATED = 143
