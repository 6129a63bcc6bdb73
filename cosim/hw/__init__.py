"""Fly a simulated schedule on Crazyflies (``cosim replay``).

:mod:`cosim.hw.plan` (result file -> flight plan), :mod:`cosim.hw.safety`
(safety envelope checks) and :mod:`cosim.hw.poly` (Poly4D fitting) are pure and
need no hardware library. :mod:`cosim.hw.replay` (the entry point),
:mod:`cosim.hw.swarm` (the flight sequence), :mod:`cosim.hw.links` and
:mod:`cosim.hw.flightlog` talk to the drones
through cflib (GPL-2.0-or-later, the optional extra ``cosim[hw]``), which is
imported only inside the functions that need it, so that ``import cosim.hw``
and ``cosim replay --dry-run`` work without it.
"""
