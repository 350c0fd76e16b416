"""Plots of scenario runs (paper Figs. 4-7). Matplotlib with the Agg backend, files only."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from cdpr_core.distribution import Producer

from .run import ScenarioResult
from .workspace import WorkspaceMap

__all__ = [
    "plot_sweep",
    "plot_timeseries",
    "plot_timing",
    "plot_trajectories",
    "plot_workspace",
]

_METHOD_LABELS = {int(p): p.name.lower().replace("_", " ") for p in Producer}
_ASSUMED = "pulley frame assumed (not printed in the paper)"


def _anchors(ax: Any, res_or_robot: Any, broken: Sequence[int], axes: tuple[int, int] = (0, 1)):
    b = res_or_robot.b
    ax.plot(b[:, axes[0]], b[:, axes[1]], "ks", ms=6, label="winches")
    for i in broken:
        ax.plot(b[i, axes[0]], b[i, axes[1]], "rx", ms=12, mew=2)
    for i, pt in enumerate(b):
        ax.annotate(str(i), (pt[axes[0]], pt[axes[1]]), xytext=(4, 4), textcoords="offset points")


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_trajectories(
    results: Sequence[ScenarioResult], t_end: Sequence[float], path: Path, title: str = ""
) -> Path:
    """Platform paths in the plane for several p (paper Fig. 4)."""
    sc = results[0].scenario
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    _anchors(ax, sc.robot, sc.broken_cables)
    cmap = plt.get_cmap("viridis")
    for i, (res, te) in enumerate(zip(results, t_end, strict=True)):
        c = cmap(i / max(1, len(results) - 1))
        lbl = f"p = {res.scenario.p:g}, t_end = {te:.3f} s"
        ax.plot(res.x[:, 0], res.x[:, 1], color=c, lw=1.2, label=lbl)
    ax.plot(*sc.start[:2], "o", color="tab:red", label="start")
    ax.plot(*sc.goal[:2], "*", color="tab:green", ms=14, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or f"{sc.name}: paths after the break ({_ASSUMED})", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_sweep(rows: Sequence[dict[str, Any]], path: Path, title: str = "") -> Path:
    """t_end and overshoot against p (log axis)."""
    p = np.array([r["p"] for r in rows])
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.0, 5.0), sharex=True)
    a1.semilogx(p, [r["t_end_s"] for r in rows], "o-")
    a1.set_ylabel("t_end [s]")
    a2.semilogx(p, [1e3 * r["overshoot_m"] for r in rows], "o-", color="tab:orange")
    a2.set_ylabel("overshoot [mm]")
    a2.set_xlabel("exponential weight p")
    for a in (a1, a2):
        a.grid(alpha=0.3, which="both")
    a1.set_title(title or f"p sweep ({_ASSUMED})", fontsize=9)
    return _save(fig, path)


def plot_timeseries(res: ScenarioResult, path: Path, t_max: float | None = None) -> Path:
    """Position, velocity, producing method and forces over time (paper Fig. 6)."""
    sc = res.scenario
    d = 3 if sc.robot.dof == 6 else 2
    sel = slice(None) if t_max is None else res.t <= t_max
    t = res.t[sel]
    fig, axs = plt.subplots(4, 1, figsize=(7.0, 9.0), sharex=True)
    names = "xyz"[:d]
    for i in range(d):
        axs[0].plot(t, res.x[sel, i], label=names[i])
        axs[0].axhline(sc.goal[i], ls=":", color=f"C{i}", lw=0.8)
        axs[1].plot(t, res.x_dot[sel, i], label=f"v{names[i]}")
    axs[1].plot(t, np.linalg.norm(res.x_dot[sel, :d], axis=1), "k", lw=1, label="|v|")
    axs[0].set_ylabel("position [m]")
    axs[1].set_ylabel("velocity [m/s]")
    used = sorted(set(res.producer.tolist()))
    axs[2].step(t, res.producer[sel], where="post")
    axs[2].set_yticks(used, [_METHOD_LABELS[u] for u in used])
    axs[2].set_ylabel("method")
    r = sc.robot
    for i in range(r.m):
        axs[3].plot(
            t, res.forces[sel, i], label=f"f{i}" + (" (broken)" if i in sc.broken_cables else "")
        )
    axs[3].axhline(r.f_min.min(), ls="--", color="gray", lw=0.8)
    axs[3].axhline(r.f_max.max(), ls="--", color="gray", lw=0.8)
    axs[3].set_ylabel("commanded force [N]")
    axs[3].set_xlabel("t [s]")
    for a in axs:
        a.grid(alpha=0.3)
    for a in (axs[0], axs[1], axs[3]):
        a.legend(fontsize=7, loc="right")
    axs[0].set_title(f"{sc.name}: method {sc.method}, p = {sc.p:g} ({_ASSUMED})", fontsize=9)
    return _save(fig, path)


def plot_workspace(
    before: WorkspaceMap,
    after: WorkspaceMap,
    path: Path,
    start: np.ndarray | None = None,
    goal: np.ndarray | None = None,
    broken: Sequence[int] = (),
    axes: tuple[int, int] = (0, 1),
    title: str = "",
) -> Path:
    """Static workspace before and after the break; LP disagreements in red (paper Fig. 5)."""
    fig, axs = plt.subplots(1, 2, figsize=(11.0, 5.0))
    for ax, m in zip(axs, (before, after), strict=True):
        X, Y = np.meshgrid(m.xs, m.ys)
        ax.plot(X[m.feasible], Y[m.feasible], ".", color="tab:blue", ms=3, label="feasible")
        if m.lp is not None:
            bad = m.lp != m.feasible
            if bad.any():
                ax.plot(X[bad], Y[bad], "o", mfc="none", color="red", ms=5, label="LP disagrees")
        _anchors(ax, before.robot, broken if m is after else (), axes)
        if start is not None:
            ax.plot(start[axes[0]], start[axes[1]], "o", color="tab:red", label="start")
        if goal is not None:
            ax.plot(goal[axes[0]], goal[axes[1]], "*", color="tab:green", ms=14, label="goal")
        ax.set_aspect("equal")
        st = m.stats()
        ax.set_title(f"{m.label}: {100 * st['feasible_fraction']:.1f}% of grid", fontsize=9)
        ax.set_xlabel(f"pose[{axes[0]}] [m]")
        ax.set_ylabel(f"pose[{axes[1]}] [m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    fig.suptitle(title or f"static workspace ({_ASSUMED})", fontsize=10)
    return _save(fig, path)


def plot_timing(
    res: ScenarioResult, compute_us: np.ndarray, path: Path, paper: dict[str, float] | None = None
) -> Path:
    """Distribution time per cycle along the trajectory, by method (paper Fig. 7)."""
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    for p in sorted(set(res.producer.tolist())):
        sel = res.producer == p
        ax.plot(res.t[sel], compute_us[sel], ".", ms=2, label=_METHOD_LABELS[p])
        ax.axhline(float(np.median(compute_us[sel])), lw=0.8, color="k", ls=":")
    for name, v in (paper or {}).items():
        ax.axhline(v, lw=1, ls="--", color="tab:red")
        ax.annotate(f"paper {name}: {v} us", (res.t[-1], v), ha="right", va="bottom", fontsize=7)
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("compute time per cycle [us]")
    ax.set_title(
        f"{res.scenario.name}, p = {res.scenario.p:g}: controller_step (A^T, w, distribution)",
        fontsize=9,
    )
    ax.legend(fontsize=7, markerscale=4)
    ax.grid(alpha=0.3, which="both")
    return _save(fig, path)
