"""``scenario``: the paper's experiments without DDS; the command line is :mod:`.cli`.

Modules: :mod:`.config` (scenario files), :mod:`.run` (the DDS-free run loop),
:mod:`.metrics`, :mod:`.workspace` (static workspace maps), :mod:`.plots` and
:mod:`.mcap` (a run as a bag). ``python -m cdpr_tools.scenario`` runs :func:`main`.
"""

from .cli import Progress, main, r1_claims, run_sweep, run_timing, write_csv, write_json

__all__ = ["Progress", "main", "r1_claims", "run_sweep", "run_timing", "write_csv", "write_json"]
