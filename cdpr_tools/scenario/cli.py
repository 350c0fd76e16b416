"""``scenario``: re-run the paper's experiments without DDS (Boumann & Bruckmann 2020, sec. 4).

Sub-commands (each writes CSV/JSON under ``--out`` and PNG plots under ``--fig-dir``)::

    scenario run       config/scenarios/r2_rescue.yaml          # one run: Fig. 6
    scenario sweep     config/scenarios/r1_rescue.yaml --p 4 8  # p sweep: Fig. 4
    scenario workspace config/scenarios/r2_rescue.yaml          # static workspace: Fig. 5
    scenario timing    config/scenarios/r1_rescue.yaml --p 8    # compute time: Fig. 7
    scenario check     config/scenarios/*.yaml                  # validate files only

The runner (:mod:`cdpr_tools.scenario.run`) couples the simulator dynamics
(``cdpr_core.dynamics``) with the force node's controller step (``cdpr_force_node``);
scenario files are described in :mod:`cdpr_tools.scenario.config`.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from cdpr_core.distribution import Producer
from cdpr_core.errors import CdprError

from .config import REPO_ROOT, Scenario, load_scenario
from .metrics import summarize
from .run import ScenarioResult, make_distributor, run_scenario, timed_controller_step

__all__ = [
    "Progress",
    "main",
    "r1_claims",
    "run_sweep",
    "run_timing",
    "write_csv",
    "write_json",
]


class Progress:
    """Plain-text progress bar on a stream (stderr by default); no dependency."""

    def __init__(self, total: int, label: str = "", stream: TextIO | None = None, width: int = 30):
        self.total, self.label, self.width = max(1, total), label, width
        self.stream = sys.stderr if stream is None else stream
        self.t0 = time.perf_counter()

    def update(self, done: int, note: str = "") -> None:
        frac = min(1.0, done / self.total)
        bar = "#" * round(frac * self.width)
        el = time.perf_counter() - self.t0
        self.stream.write(
            f"\r{self.label} [{bar:<{self.width}}] {done}/{self.total} {el:5.1f} s {note:<20}"
        )
        if done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


# ---- result files ------------------------------------------------------------------------------


def write_csv(res: ScenarioResult, path: Path) -> Path:
    """Time series: t, pose, velocity, commanded/applied forces, method, wrench, residual."""
    n, m, nw = res.x.shape[1], res.forces.shape[1], res.w.shape[1]
    header = (
        ["t"]
        + [f"x{i}" for i in range(n)]
        + [f"xdot{i}" for i in range(n)]
        + [f"f{i}" for i in range(m)]
        + [f"f_applied{i}" for i in range(m)]
        + ["method", "wrench_met"]
        + [f"w{i}" for i in range(nw)]
        + [f"residual{i}" for i in range(nw)]
        + ["compute_us"]
    )
    cols = np.column_stack(
        [res.t, res.x, res.x_dot, res.forces, res.applied, res.producer, res.wrench_met,
         res.w, res.residual, res.compute_ns * 1e-3]
    )  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(header)
        wr.writerows([f"{v:.9g}" for v in row] for row in cols)
    return path


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, float | np.floating):
        return None if not math.isfinite(float(obj)) else round(float(obj), 9)
    if isinstance(obj, np.integer | np.bool_):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    return obj


def write_json(data: Any, path: Path) -> Path:
    """JSON with NaN written as null and floats rounded to 9 digits."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_clean(data), indent=2) + "\n")
    return path


# ---- experiments -------------------------------------------------------------------------------


def run_sweep(
    scenario: Scenario, ps: Sequence[float], progress: Progress | None = None
) -> tuple[list[ScenarioResult], list[dict[str, Any]]]:
    """Run the scenario once per p; return the runs and their summaries."""
    runs, rows = [], []
    for i, p in enumerate(ps):
        res = run_scenario(scenario, p=p)
        runs.append(res)
        rows.append(summarize(res))
        if progress is not None:
            progress.update(i + 1, f"p = {p:g}")
    return runs, rows


def r1_claims(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The paper's section 4.2 claims, evaluated on sweep summaries (sorted by p).

    overshoot_falls : overshoot never grows with p (within 0.1 mm) and falls overall.
    t_end_4_to_10 : relative reduction of t_end from p = 4 to p = 10 (claim: > 0.2).
    t_end_flat_from_25 : largest relative change of t_end among p >= 25 vs. p = 25.
    """
    rows = sorted(rows, key=lambda r: r["p"])
    ov = np.array([r["overshoot_m"] for r in rows])
    by_p = {r["p"]: r for r in rows}
    out: dict[str, Any] = {
        "overshoot_falls": bool(np.all(np.diff(ov) <= 1e-4) and ov[-1] < ov[0]),
    }
    if 4.0 in by_p and 10.0 in by_p:
        t4, t10 = by_p[4.0]["t_end_s"], by_p[10.0]["t_end_s"]
        out["t_end_4_to_10"] = (t4 - t10) / t4
        out["t_end_4_to_10_more_than_fifth"] = bool((t4 - t10) / t4 > 0.2)
    if 25.0 in by_p:
        t25 = by_p[25.0]["t_end_s"]
        hi = [abs(r["t_end_s"] - t25) / t25 for r in rows if r["p"] >= 25.0]
        out["t_end_flat_from_25"] = max(hi)
    return out


def run_timing(
    scenario: Scenario, repeats: int, progress: Progress | None = None
) -> tuple[ScenarioResult, np.ndarray, dict[str, Any]]:
    """Re-time every cycle of one trajectory ``repeats`` times (paper Fig. 7).

    The trajectory is simulated once; then each recorded state is fed through a fresh
    distributor's controller step in order, ``repeats`` times. Per step the minimum over the
    repeats is kept (the least disturbed sample on a shared machine); mean and median per
    phase are reported both for that minimum and for all samples.
    """
    res = run_scenario(scenario)
    samples = np.zeros((repeats, res.t.size))
    for r in range(repeats):
        dist = make_distributor(scenario)
        for k in range(res.t.size):
            for i in np.flatnonzero(~res.intact[k] & dist.active):
                dist.remove_cable(int(i))
            _, _, ns = timed_controller_step(
                scenario.robot, dist, res.x[k], res.x_dot[k], scenario.goal, scenario.gains
            )
            samples[r, k] = ns * 1e-3
        if progress is not None:
            progress.update(r + 1, f"repeat {r + 1}")
    best = samples.min(axis=0)
    skip = 5  # warm-up, as the paper's Fig. 7 notes
    stats: dict[str, Any] = {"repeats": repeats, "skip_first_steps": skip, "phases": {}}
    for p in sorted(set(res.producer[skip:].tolist())):
        sel = np.flatnonzero(res.producer == p)
        sel = sel[sel >= skip]
        stats["phases"][Producer(p).name.lower()] = {
            "steps": int(sel.size),
            "best_mean_us": float(best[sel].mean()),
            "best_median_us": float(np.median(best[sel])),
            "all_mean_us": float(samples[:, sel].mean()),
            "all_median_us": float(np.median(samples[:, sel])),
            "all_p99_us": float(np.percentile(samples[:, sel], 99)),
        }
    return res, best, stats


# ---- command line ------------------------------------------------------------------------------


def _dirs(args: argparse.Namespace, scenario: Scenario) -> tuple[Path, Path]:
    out = Path(args.out) if args.out else REPO_ROOT / "results" / scenario.name
    fig = Path(args.fig_dir) if args.fig_dir else out
    return out, fig


def _fmt(v: Any, unit: str = "", scale: float = 1.0, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v * scale:.{digits}f}{unit}"


def _cmd_run(args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario)
    if args.p is not None:
        sc = replace(sc, p=float(args.p))
    if args.duration is not None:
        sc = replace(sc, duration=float(args.duration))
    out, fig = _dirs(args, sc)
    res = run_scenario(sc)
    summary = summarize(res)
    summary["paper"] = dict(sc.paper)
    write_csv(res, out / f"{sc.name}.csv")
    write_json(summary, out / f"{sc.name}.json")
    if args.mcap:
        from .mcap import write_mcap  # needs the ROS environment (scripts/env.sh)

        write_mcap(res, out / f"{sc.name}.mcap")
    if not args.no_plots:
        from .plots import plot_timeseries, plot_trajectories

        plot_timeseries(res, fig / f"{sc.name}_timeseries.png", t_max=args.plot_until)
        plot_trajectories([res], [summary["t_end_s"]], fig / f"{sc.name}_path.png")
    _print_run(summary)
    print(f"results: {out}", file=sys.stderr)
    return 0


def _print_run(s: dict[str, Any]) -> None:
    print(f"scenario {s['scenario']} (robot {s['robot']}, method {s['method']}, p = {s['p']:g})")
    print(f"  status            {s['status']}")
    print(f"  t_end             {_fmt(s['t_end_s'], ' s')}   (within {1e3 * s['tol_position_m']:g}"
          f" mm and < {s['tol_speed_mps']:g} m/s until the end)")  # fmt: skip
    print(f"  first within tol  {_fmt(s['t_first_s'], ' s')}")
    print(f"  overshoot         {_fmt(s['overshoot_m'], ' mm', 1e3, 2)}")
    print(f"  peak speed        {_fmt(s['peak_speed_mps'], ' m/s', 1.0, 2)}")
    b = s["bounds"]
    print(f"  forces            {b['f_min_N']:.2f} .. {b['f_max_N']:.2f} N, within bounds: "
          f"{b['within_bounds']}, f_max reached: {b['f_max_reached']}")  # fmt: skip
    print("  phases            " + ", ".join(
        f"{p['method']} {p['t_start']:.3f}-{p['t_end']:.3f} s" for p in s["phases"]))  # fmt: skip
    for sw in s["switches"]:
        jump, near = sw["force_jump_N"], sw["typical_step_change_N"]
        print(f"  switch t = {sw['t']:.3f} s  {sw['from']} -> {sw['to']}: jump "
              f"{jump:.2f} N (neighbouring steps {near:.2f} N)")  # fmt: skip
    if s["residual_max"]:
        print(f"  wrench error      max {s['residual_max']:.1f}, rms {s['residual_rms']:.1f} "
              "(steps without a feasible solution)")  # fmt: skip


def _cmd_sweep(args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario)
    ps = [float(p) for p in (args.p or sc.sweep_p or [sc.p])]
    out, fig = _dirs(args, sc)
    prog = None if args.quiet else Progress(len(ps), f"sweep {sc.name}")
    runs, rows = run_sweep(sc, ps, prog)
    claims = r1_claims(rows)
    write_json({"runs": rows, "claims": claims, "paper": dict(sc.paper)}, out / "sweep.json")
    with (out / "sweep.csv").open("w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["p", "t_end_s", "t_first_s", "overshoot_mm", "peak_speed_mps", "nc_until_s"])
        for r in rows:
            nc = [ph["t_end"] for ph in r["phases"] if ph["method"] == "nearest_corner"]
            wr.writerow([r["p"], r["t_end_s"], r["t_first_s"], 1e3 * r["overshoot_m"],
                         r["peak_speed_mps"], nc[-1] if nc else ""])  # fmt: skip
    if not args.no_plots:
        from .plots import plot_sweep, plot_trajectories

        plot_trajectories(runs, [r["t_end_s"] for r in rows], fig / f"{sc.name}_sweep_paths.png")
        plot_sweep(rows, fig / f"{sc.name}_sweep.png")
    print(f"{'p':>8} {'t_end [s]':>10} {'overshoot [mm]':>15} {'peak |v| [m/s]':>15}")
    for r in rows:
        print(f"{r['p']:>8g} {_fmt(r['t_end_s']):>10} {_fmt(r['overshoot_m'], '', 1e3, 2):>15} "
              f"{r['peak_speed_mps']:>15.2f}")  # fmt: skip
    print("claims:", json.dumps(_clean(claims)))
    return 0


def _cmd_workspace(args: argparse.Namespace) -> int:
    from .workspace import scenario_workspaces

    all_stats = {}
    for file in args.scenario:
        sc = load_scenario(file)
        out, fig = _dirs(args, sc)
        grid = tuple(args.grid) if args.grid else None
        t0 = time.perf_counter()
        before, after = scenario_workspaces(sc, grid=grid, with_lp=not args.no_lp)
        stats = {"before": before.stats(), "after": after.stats(),
                 "seconds": time.perf_counter() - t0}  # fmt: skip
        stats["start_feasible_after"] = _grid_lookup(after, sc.start, sc.workspace_axes)
        stats["goal_feasible_after"] = _grid_lookup(after, sc.goal, sc.workspace_axes)
        all_stats[sc.name] = stats
        write_json(stats, out / "workspace.json")
        if not args.no_plots:
            from .plots import plot_workspace

            plot_workspace(before, after, fig / f"{sc.name}_workspace.png", sc.start, sc.goal,
                           sc.broken_cables, sc.workspace_axes,
                           f"{sc.name}: static workspace, {sc.feasible_method} vs LP")  # fmt: skip
        for m in (stats["before"], stats["after"]):
            lp = f", LP {100 * m['lp_fraction']:.1f}%, agree {100 * m['agree_fraction']:.2f}%" if (
                "lp_fraction" in m) else ""  # fmt: skip
            print(
                f"{sc.name:>18} {m['label']:<26} feasible {100 * m['feasible_fraction']:.1f}%{lp}"
            )
    return 0


def _grid_lookup(m: Any, pose: np.ndarray, axes: tuple[int, int]) -> bool | None:
    i = int(np.argmin(np.abs(m.xs - pose[axes[0]])))
    j = int(np.argmin(np.abs(m.ys - pose[axes[1]])))
    return bool(m.lp[j, i] if m.lp is not None else m.feasible[j, i])


def _cmd_timing(args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario)
    if args.p is not None:
        sc = replace(sc, p=float(args.p))
    repeats = args.repeats or sc.timing_repeats
    out, fig = _dirs(args, sc)
    prog = None if args.quiet else Progress(repeats, f"timing {sc.name}")
    res, best, stats = run_timing(sc, repeats, prog)
    stats["p"] = sc.p
    stats["paper_mean_us"] = dict(sc.paper.get("timing_mean_us", {}))
    write_json(stats, out / "timing.json")
    if not args.no_plots:
        from .plots import plot_timing

        plot_timing(res, best, fig / f"{sc.name}_timing.png", stats["paper_mean_us"] or None)
    print(f"{'phase':>16} {'steps':>6} {'best mean':>10} {'best median':>12} {'all mean':>9} "
          f"{'all median':>11} {'paper mean':>11}")  # fmt: skip
    for name, ph in stats["phases"].items():
        paper = stats["paper_mean_us"].get(name)
        print(f"{name:>16} {ph['steps']:>6} {ph['best_mean_us']:>10.1f} "
              f"{ph['best_median_us']:>12.1f} {ph['all_mean_us']:>9.1f} "
              f"{ph['all_median_us']:>11.1f} {_fmt(paper, '', 1.0, 1):>11}")  # fmt: skip
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    for file in args.scenario:
        sc = load_scenario(file)
        print(f"{file}: ok ({sc.name}, robot {sc.robot.name}, {sc.robot.m} cables, "
              f"breaks {list(sc.broken_cables)}, {sc.steps} steps)")  # fmt: skip
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="scenario",
        description="Deterministic, DDS-free CDPR scenario runner: the simulator's dynamics "
        "and the force node's distribution, driven by config/scenarios/*.yaml.",
        epilog="Example: scenario sweep config/scenarios/r1_rescue.yaml --p 4 8 10 20",
    )
    sub = ap.add_subparsers(dest="command", required=True)

    def common(p: argparse.ArgumentParser, many: bool = False) -> None:
        p.add_argument("scenario", nargs="+" if many else None, help="scenario YAML file")
        p.add_argument("--out", help="directory for CSV/JSON results (default results/<name>)")
        p.add_argument("--fig-dir", help="directory for PNG plots (default: --out)")
        p.add_argument("--no-plots", action="store_true", help="write no PNG files")
        p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = sub.add_parser("run", help="run one scenario (Fig. 6-like time series)")
    common(p)
    p.add_argument("--p", type=float, help="override the nearest-corner exponent p")
    p.add_argument("--duration", type=float, help="override the simulated time [s]")
    p.add_argument("--plot-until", type=float, default=None, help="time axis limit of the plot")
    p.add_argument("--mcap", action="store_true",
                   help="also write a rosbag2 MCAP (needs the ROS environment)")  # fmt: skip
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("sweep", help="run once per p and tabulate t_end / overshoot (Fig. 4)")
    common(p)
    p.add_argument("--p", type=float, nargs="+", help="p values (default: the file's sweep.p)")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("workspace", help="static workspace before/after the break (Fig. 5)")
    common(p, many=True)
    p.add_argument("--grid", type=int, nargs=2, metavar=("NX", "NY"), help="grid points")
    p.add_argument("--no-lp", action="store_true", help="skip the LP cross-check (scipy)")
    p.set_defaults(func=_cmd_workspace)

    p = sub.add_parser("timing", help="compute time per cycle along the trajectory (Fig. 7)")
    common(p)
    p.add_argument("--p", type=float, help="override p (the paper used 8)")
    p.add_argument("--repeats", type=int, help="timing repeats (default: timing.repeats)")
    p.set_defaults(func=_cmd_timing)

    p = sub.add_parser("check", help="validate scenario files and exit")
    p.add_argument("scenario", nargs="+")
    p.set_defaults(func=_cmd_check)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point ``scenario``; returns the exit status (2 for a bad scenario)."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except CdprError as err:
        print(f"scenario: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
