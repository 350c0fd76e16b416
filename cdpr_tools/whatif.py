"""``whatif``: re-run the force distribution of a recorded run with other parameters, offline.

For every recorded setpoint (``/cdpr/winch_setpoint``) the tool takes the platform state that
setpoint was computed from (``state_stamp``), and calls the force node's own cycle,
:func:`cdpr_core.controller.controller_step`, with the parameters in force at that cycle.
It writes a new bag (the re-evaluated setpoints on the setpoint topic, plus the recorded
states, cable breaks and parameter events), a per-cycle CSV, a PNG of recorded vs re-evaluated
forces, a JSON summary, and prints a one-screen summary.

Parameters, the rule:

- The run starts from the force node's parameters stored by the recorder in the bag's
  ``cdpr_run`` metadata record (``--initial-params FILE`` supplies or replaces them, e.g.
  for a bag whose recorder started before the node).
- Every accepted change of ``/cdpr_force_node`` recorded on ``/parameter_events`` is applied at
  the cycle the node applied it: the node stamps the event *before* its post-set callback
  builds the new distributor, and the tick swaps that in at the next cycle boundary, so the
  change takes effect at the first setpoint stamped after the event, or a few cycles later.
  The tool finds that cycle by re-evaluating the candidates (old / new parameters) against the
  recorded setpoint, within ``--max-delay`` seconds, and reports the delay.
- Overrides (``-p name:=value``, ``--params-file``; ``-p`` wins over the file) replace the
  recorded value of that parameter for the whole run: recorded changes of an overridden
  parameter are ignored, recorded changes of the other parameters still apply at their cycles.
- Cables: a cable is removed from the cycle on which the state used says it is broken (the
  node's rule), or the recorded setpoint shows it inactive. ``--cables 0,2,3,4`` replaces that
  with a fixed intact set for the whole run; ``--break I@T`` adds a break of cable I at T
  seconds after the platform's release (the time axis of run_analysis / plot_fig6).
- Cycles the node held (recorded ``safe_hold`` with w = 0: stale state, or no state yet) stay
  held; cycles whose state the recorder lost are skipped and counted.

Without overrides the re-evaluation must reproduce the recorded setpoints (the faithfulness
check; ``--check`` makes the exit code 1 when it does not).

Usage::

    whatif bags/run.mcap                                   # faithfulness check only
    whatif bags/run.mcap -p p:=50.0 -p method:=slack_qp    # what-if
    whatif bags/run.mcap --params-file other.yaml --break 3@0.5 -o /tmp/run_p50.mcap

The code: :mod:`cdpr_tools.whatif_recording` (the bag and the parameters),
:mod:`cdpr_tools.whatif_eval` (re-evaluation and comparison), :mod:`cdpr_tools.whatif_report`
(bag, CSV, PNG, summary); this module runs them (:func:`run_whatif`) and is the command line.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from cdpr_core.errors import CdprError
from cdpr_tools.bag import BagError
from cdpr_tools.whatif_eval import (
    Schedule,
    WhatIf,
    diff_stats,
    method_counts,
    reevaluate,
    residual_norms,
    spikes,
)
from cdpr_tools.whatif_recording import (
    Cycle,
    ParamChange,
    Recording,
    WhatIfError,
    check_values,
    load_recording,
    parse_overrides,
    pose_from_state,
)
from cdpr_tools.whatif_report import format_summary, plot, write_bag, write_csv

__all__ = [
    "Cycle",
    "ParamChange",
    "Recording",
    "Schedule",
    "WhatIf",
    "WhatIfError",
    "check_values",
    "load_recording",
    "main",
    "parse_overrides",
    "pose_from_state",
    "reevaluate",
    "run_whatif",
]


# ------------------------------------------------------------------------------- the run
def run_whatif(
    bag: str | Path,
    overrides: Mapping[str, Any] | None = None,
    *,
    cables: Sequence[int] | None = None,
    breaks: Sequence[tuple[int, float]] = (),
    initial_params: Mapping[str, Any] | None = None,
    out: str | Path | None = None,
    write_outputs: bool = True,
    tol: float = 1e-9,
    max_delay_s: float = 0.5,
    validate_crcs: bool = True,
) -> tuple[dict[str, Any], Recording, WhatIf, WhatIf]:
    """Faithful pass (recorded parameters) then, with overrides/cables/breaks, the what-if.

    Returns (summary, recording, faithful result, what-if result); the two results are the
    same object without overrides. Outputs go to ``out`` (.mcap; .csv/.png/.json beside it).
    """
    t_wall = time.perf_counter()
    overrides = dict(overrides or {})
    rec = load_recording(bag, initial_params=initial_params, validate_crcs=validate_crcs)
    check_values({**rec.initial, **overrides}, rec.robot)
    t_loaded = time.perf_counter()
    faithful = reevaluate(rec, tol=tol, max_delay_s=max_delay_s)
    what_if = faithful
    if overrides or cables is not None or breaks:
        what_if = reevaluate(
            rec, overrides, schedule=faithful.schedule, cables=cables, breaks=breaks, tol=tol
        )
    span = (rec.cycles[-1].stamp_ns - rec.cycles[0].stamp_ns) * 1e-9
    kinds = {k: what_if.kind.count(k) for k in ("computed", "held", "no_state")}
    fid = diff_stats(rec, faithful, tol)
    summary: dict[str, Any] = {
        "bag": str(rec.path),
        "robot": rec.robot.name,
        "cycles": len(rec.cycles),
        "first_cycle": rec.cycles[0].cycle,
        "last_cycle": rec.cycles[-1].cycle,
        "kinds": kinds,
        "notes": rec.notes,
        "initial_source": rec.initial_source,
        "initial": {k: rec.initial[k] for k in sorted(rec.initial)},
        "overrides": overrides,
        "cables": None if cables is None else list(cables),
        "breaks": [list(b) for b in breaks],
        "changes": [{"stamp_ns": c.stamp_ns, "values": c.values} for c in rec.changes],
        "faithful": fid,
        "faithful_ok": fid["cycles_over_tol"] == 0
        and fid["max_abs_dw"] <= tol
        and fid["method_mismatches"] == 0,
        "whatif": diff_stats(rec, what_if, tol),
        "spikes": spikes(rec, what_if, overrides, cables, breaks),
        "recorded_methods": method_counts([c.method for c in rec.cycles]),
        "whatif_methods": method_counts(what_if.method),
        "recorded_max_residual": max((c.residual_norm for c in rec.cycles), default=0.0),
        "whatif_max_residual": float(np.nanmax(residual_norms(what_if), initial=0.0)),
        "recorded_span_s": span,
        "eval_s": what_if.eval_s,
        "faithful_eval_s": faithful.eval_s,
        "load_s": t_loaded - t_wall,
        "speedup": span / what_if.eval_s if what_if.eval_s > 0 else math.inf,
        "tol_N": tol,
    }
    if write_outputs:
        out_path = Path(out) if out else rec.path.with_name(rec.path.stem + "_whatif.mcap")
        files = {
            "bag": out_path,
            "csv": out_path.with_suffix(".csv"),
            "png": out_path.with_suffix(".png"),
            "json": out_path.with_suffix(".json"),
        }
        label = ", ".join(f"{k}={v}" for k, v in overrides.items()) or "recorded parameters"
        plot(files["png"], rec, what_if, f"{rec.path.name}: recorded vs what-if ({label})")
        write_csv(files["csv"], rec, what_if)
        summary["files"] = {k: str(v) for k, v in files.items()}
        meta = {
            "source": str(rec.path),
            "overrides": yaml.safe_dump(overrides),
            "cables": str(summary["cables"]),
            "breaks": json.dumps(summary["breaks"]),
            "switch_cycles": json.dumps(what_if.schedule.switch_cycle),
        }
        write_bag(files["bag"], rec, what_if, meta)
    summary["total_s"] = time.perf_counter() - t_wall
    if write_outputs:
        Path(summary["files"]["json"]).write_text(json.dumps(summary, indent=1, default=str))
    return summary, rec, faithful, what_if


def _break_arg(text: str) -> tuple[int, float]:
    cable, _sep, t = text.partition("@")
    try:
        return int(cable), float(t)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--break needs CABLE@SECONDS, got {text!r}") from None


def _cables_arg(text: str) -> list[int]:
    try:
        return [int(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--cables needs e.g. 0,2,3,4, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="whatif",
        description=__doc__.split("\n\n")[0],
        epilog="Rule: overrides replace the recorded value for the whole run; recorded "
        "changes of other parameters apply at the cycle the node applied them.",
    )
    ap.add_argument("bag", type=Path, help="recorded run (.mcap)")
    ap.add_argument(
        "-p",
        dest="pairs",
        action="append",
        default=[],
        metavar="NAME:=VALUE",
        help="override a force-node parameter (repeatable), e.g. p:=50.0",
    )
    ap.add_argument(
        "--params-file",
        type=Path,
        help="overrides from a params YAML (cdpr_force_node: ros__parameters: ...); -p wins",
    )
    ap.add_argument(
        "--initial-params",
        type=Path,
        help="starting parameters when the bag "
        "has none (or to replace them); recorded changes still apply",
    )
    ap.add_argument(
        "--cables",
        type=_cables_arg,
        metavar="I,J,...",
        help="intact cables for the whole run (replaces the recorded breaks)",
    )
    ap.add_argument(
        "--break",
        dest="breaks",
        type=_break_arg,
        action="append",
        default=[],
        metavar="CABLE@T",
        help="extra break of CABLE at T s after the release",
    )
    ap.add_argument("-o", "--output", type=Path, help="output bag [<bag>_whatif.mcap]")
    ap.add_argument("--tol", type=float, default=1e-9, help="force match tolerance [N]")
    ap.add_argument(
        "--max-delay",
        type=float,
        default=0.5,
        metavar="SEC",
        help="latest a recorded change may take effect after its event",
    )
    ap.add_argument(
        "--check",
        action="store_true",
        help="exit 1 unless the recorded parameters reproduce the bag",
    )
    ap.add_argument(
        "--no-crc-check",
        action="store_true",
        help="read chunks whose CRC does not match (they still have to decompress)",
    )
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        overrides = parse_overrides(args.pairs, args.params_file)
        initial = (
            parse_overrides((), args.initial_params, initial=True) if args.initial_params else None
        )
        summary, *_ = run_whatif(
            args.bag,
            overrides,
            cables=args.cables,
            breaks=args.breaks,
            initial_params=initial,
            out=args.output,
            tol=args.tol,
            max_delay_s=args.max_delay,
            validate_crcs=not args.no_crc_check,
        )
    except (WhatIfError, CdprError, BagError) as err:
        print(f"whatif: error: {err}", file=sys.stderr)
        return 2
    print(format_summary(summary))
    return 1 if args.check and not summary["faithful_ok"] else 0


if __name__ == "__main__":
    sys.exit(main())
