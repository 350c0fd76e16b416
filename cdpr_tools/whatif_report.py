"""``whatif``'s outputs: the re-evaluated bag, the per-cycle CSV, the PNG and the
one-screen summary."""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cdpr_core.distribution import Producer
from cdpr_ros_common import topics
from cdpr_tools.bag import BagWriter
from cdpr_tools.whatif_eval import METHOD_NAMES, WhatIf, residual_norms
from cdpr_tools.whatif_recording import Recording

__all__ = ["format_summary", "plot", "write_bag", "write_csv"]


# --------------------------------------------------------------------------------- outputs
def write_bag(path: Path, rec: Recording, res: WhatIf, meta: Mapping[str, str]) -> None:
    """Re-evaluated setpoints on the setpoint topic, the recorded states/breaks/events as is."""
    from rclpy.serialization import serialize_message

    from cdpr_msgs.msg import WinchSetpoint

    def qos(name: str, default: Any) -> Any:
        return rec.qos.get(name) or [default]

    rows: list[tuple[int, str, bytes, int]] = []
    for m in [*rec.state_msgs, *rec.other_msgs]:
        rows.append((m.log_time_ns, m.topic, m.data, m.publish_time_ns))
    msg = WinchSetpoint()
    for k, c in enumerate(rec.cycles):
        if res.kind[k] == "no_state":
            continue
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(c.stamp_ns, 1_000_000_000)
        msg.header.frame_id = "base"
        msg.state_stamp.sec, msg.state_stamp.nanosec = divmod(c.state_ns, 1_000_000_000)
        msg.forces = res.forces[k].tolist()
        msg.cable_active = res.active[k].tolist()
        producer = Producer(int(res.method[k]))
        msg.method, msg.method_name = int(producer), METHOD_NAMES[producer]
        r = res.residual[k]
        msg.wrench_met = bool(producer in (Producer.PUNCTURE, Producer.IMPROVED_CLOSED_FORM))
        msg.desired_wrench = res.wrench[k].tolist()
        msg.achieved_wrench = (res.wrench[k] - r).tolist()
        msg.residual_norm = float(math.sqrt(float(r @ r)))
        msg.compute_time = res.eval_s / max(len(rec.cycles), 1)
        msg.cycle = c.cycle
        rows.append((c.log_ns, topics.SETPOINT.name, serialize_message(msg), c.stamp_ns))
    rows.sort(key=lambda r: r[0])
    with BagWriter(path, overwrite=True, library="cdpr_tools.whatif") as bag:
        specs = {t.name: t for t in topics.TOPICS}
        for name in {r[1] for r in rows} | {topics.SETPOINT.name, topics.STATE.name}:
            bag.add_topic(name, specs[name].type_name, qos(name, specs[name].qos))
        for log_ns, name, data, pub_ns in rows:
            bag.write(name, data, log_ns, pub_ns)
        if "cdpr_run" in rec.metadata:
            bag.add_metadata("cdpr_run", rec.metadata["cdpr_run"])
        bag.add_metadata("cdpr_whatif", dict(meta))


def write_csv(path: Path, rec: Recording, res: WhatIf) -> None:
    m = rec.robot.m
    rnorm = residual_norms(res)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "cycle",
                "t_s",
                "kind",
                "gains_gen",
                "dist_gen",
                "recorded_method",
                "whatif_method",
                "max_abs_df_N",
                "rms_df_N",
                "recorded_residual",
                "whatif_residual",
                *[f"f_rec_{i}" for i in range(m)],
                *[f"f_new_{i}" for i in range(m)],
            ]
        )
        for k, c in enumerate(rec.cycles):
            d = res.forces[k] - c.forces
            new_m = "" if res.method[k] < 0 else METHOD_NAMES[Producer(int(res.method[k]))]
            w.writerow(
                [
                    c.cycle,
                    f"{(c.state_ns - rec.t0_ns) * 1e-9:.6f}" if c.state_ns else "",
                    res.kind[k],
                    res.schedule.gains_gen[k],
                    res.schedule.dist_gen[k],
                    METHOD_NAMES[Producer(c.method)] if c.method in iter(Producer) else c.method,
                    new_m,
                    f"{np.max(np.abs(d)):.6g}",
                    f"{np.sqrt(np.mean(d**2)):.6g}",
                    f"{c.residual_norm:.6g}",
                    f"{rnorm[k]:.6g}",
                    *[f"{v:.12g}" for v in c.forces],
                    *[f"{v:.12g}" for v in res.forces[k]],
                ]
            )


def plot(path: Path, rec: Recording, res: WhatIf, title: str) -> None:
    """Recorded (solid) vs re-evaluated (dashed) forces, per-cycle difference, methods."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = np.array([k != "no_state" for k in res.kind]) & np.array(
        [c.state_ns > 0 for c in rec.cycles]
    )
    t = np.array([(c.state_ns - rec.t0_ns) * 1e-9 for c in rec.cycles])[ok]
    rec_f = np.array([c.forces for c in rec.cycles])[ok]
    new_f = res.forces[ok]
    fig, ax = plt.subplots(
        3, 1, figsize=(10, 8), sharex=True, gridspec_kw={"height_ratios": [3, 1.4, 1]}
    )
    for i in range(rec.robot.m):
        (line,) = ax[0].plot(t, rec_f[:, i], lw=1.2, label=f"cable {i} recorded")
        ax[0].plot(t, new_f[:, i], "--", lw=1.0, color=line.get_color(), label=f"cable {i} what-if")
    ax[0].set_ylabel("force [N]")
    ax[0].legend(ncol=2, fontsize=7, loc="upper right")
    ax[0].set_title(title, fontsize=9)
    dmax = np.max(np.abs(new_f - rec_f), axis=1) if len(t) else np.zeros(0)
    ax[1].semilogy(t, np.maximum(dmax, 1e-16), lw=0.8)
    ax[1].set_ylabel("max |Δf| [N]")
    ax[2].step(t, np.array([c.method for c in rec.cycles])[ok], where="post", label="recorded")
    ax[2].step(t, res.method[ok], "--", where="post", label="what-if")
    ax[2].set_yticks([int(p) for p in Producer], [METHOD_NAMES[p] for p in Producer], fontsize=7)
    ax[2].legend(fontsize=7)
    ax[2].set_xlabel("t [s] since release")
    for k in res.schedule.switch_cycle:
        if k is not None and rec.cycles[k].state_ns:
            for a in ax:
                a.axvline((rec.cycles[k].state_ns - rec.t0_ns) * 1e-9, color="k", ls=":", lw=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def format_summary(s: Mapping[str, Any]) -> str:
    """The one-screen summary."""
    k = s["kinds"]
    lines = [
        f"whatif: {s['bag']}  (robot {s['robot']})",
        f"cycles      : {s['cycles']} recorded ({s['first_cycle']}..{s['last_cycle']}): "
        f"{k['computed']} computed, {k['held']} held (stale/no state), "
        f"{k['no_state']} skipped (state not in the bag)",
    ]
    lines += [f"  note      : {n}" for n in s["notes"]]
    lines.append(f"start       : {s['initial_source']}; {len(s['changes'])} recorded change(s)")
    for sp in s["spikes"]:
        vals = ", ".join(f"{a}={b}" for a, b in sp["values"].items())
        if sp.get("cycle") is None:
            lines.append(f"  change    : {vals}: never took effect in the recorded cycles")
        elif "recorded_jump_N" not in sp:
            lines.append(f"  change    : {vals} at cycle {sp['cycle']}")
        else:
            lines.append(
                f"  change    : {vals} at cycle {sp['cycle']} (t = {sp['t_s']:.3f} s, "
                f"{sp['delay_cycles']} cycle(s) / {sp['delay_ms']:.2f} ms after the event"
                f"{', FORCED' if sp['forced'] else ''})"
            )
            lines.append(
                f"    jump    : recorded {sp['recorded_jump_N']:.4f} N, what-if "
                f"{sp['whatif_jump_N']:.4f} N (extra {sp['extra_spike_N']:+.2e} N); change "
                f"alone {sp['param_jump_N']:.4f} N; step per new state: median "
                f"{sp['typical_jump_N']:.4f} N, p99 {sp['p99_jump_N']:.4f} N"
            )
    ov = ", ".join(f"{a}={b}" for a, b in s["overrides"].items()) or "none"
    lines.append(f"overrides   : {ov} (replace the recorded value for the whole run)")
    cab = "as recorded" if s["cables"] is None else f"intact {s['cables']}"
    if s["breaks"]:
        cab += "; breaks " + ", ".join(f"cable {i} at {t:g} s" for i, t in s["breaks"])
    lines.append(f"cables      : {cab}")
    f = s["faithful"]
    verdict = "YES" if s["faithful_ok"] else "NO"
    lines.append(
        f"faithful    : {verdict}: recorded parameters give max |Δf| {f['max_abs_df_N']:.3g} N, "
        f"max |Δw| {f['max_abs_dw']:.3g}, {f['cycles_over_tol']} cycle(s) > {s['tol_N']:g} N, "
        f"{f['method_mismatches']} method / {f['active_mismatches']} cable-set mismatch(es)"
    )
    w = s["whatif"]
    lines.append(
        f"what-if     : max |Δf| {w['max_abs_df_N']:.4g} N, rms {w['rms_df_N']:.4g} N "
        f"(worst cycle rms {w['max_rms_df_N']:.4g} N); {w['cycles_over_tol']} cycle(s) differ, "
        f"{w['method_mismatches']} change method"
    )
    lines.append(
        f"residual    : max ||A^T f + w|| recorded {s['recorded_max_residual']:.4g}, "
        f"what-if {s['whatif_max_residual']:.4g}"
    )
    lines.append(f"methods     : recorded {s['recorded_methods']}")
    lines.append(f"              what-if  {s['whatif_methods']}")
    lines.append(
        f"speed       : {s['cycles']} cycles in {s['eval_s']:.3f} s for "
        f"{s['recorded_span_s']:.3f} s of recording = {s['speedup']:.1f}x real time "
        f"(faithful pass {s['faithful_eval_s']:.3f} s, total {s.get('total_s', 0):.2f} s "
        f"incl. reading {s['load_s']:.2f} s)"
    )
    for name, p in s.get("files", {}).items():
        lines.append(f"{name:<12}: {p}")
    return "\n".join(lines)
