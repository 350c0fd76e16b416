"""Issue #16 measurement: force jumps at the method switches with and without bumpless
transfer (the force-rate limit and the WFW blend, cdpr_core/transfer.py), on the r = 1,
r = 2 and IPAnema 1 rescues of config/scenarios/. Prints one markdown table
(docs/results.md, 5d).

Per run: each switch's largest per-cycle |df| beside the median of its 20 neighbouring
cycles, and the wrench error integrated over the switch (10 steps before to 50 after,
cdpr_tools.scenario.metrics); the wrench error integrated over every step where a feasible
method produced the forces (what the blend band and the limiter cost where the wrench could
have been met: 0 without them); the rescue outcome (t_end, overshoot).

Run: .venv/bin/python bench/switches.py [--configs 0:0 3000:0 0:10 3000:10]
(each config is max_force_rate [N/s] : blend_margin [N]; the defaults are 3000:10)
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from cdpr_core.distribution import Producer
from cdpr_tools.scenario.config import load_scenario
from cdpr_tools.scenario.metrics import summarize
from cdpr_tools.scenario.run import run_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ("r1_rescue", "r2_rescue", "ipanema1_rescue")
FEASIBLE = (Producer.PUNCTURE, Producer.IMPROVED_CLOSED_FORM, Producer.FEASIBILITY_LP)


def _config(text: str) -> tuple[float, float]:
    rate, _, margin = text.partition(":")
    return float(rate), float(margin or 0.0)


def inside_error(res) -> float:
    """∫ ||A^T f + w|| dt over the steps a feasible method produced [N s]."""
    feas = np.isin(res.producer, [int(p) for p in FEASIBLE])
    return float(np.linalg.norm(res.residual[feas], axis=1).sum() * res.scenario.dt)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument(
        "--configs", nargs="+", type=_config, default=[(0, 0), (3000, 0), (0, 10), (3000, 10)],
        help="max_force_rate:blend_margin pairs [N/s]:[N]",
    )  # fmt: skip
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    args = ap.parse_args()
    print(
        "| scenario | max_force_rate [N/s] | blend_margin [N] | switches (t: from → to: largest "
        "step / neighbours' median [N], wrench error over the switch [N s]) | wrench error "
        "where feasible [N s] | t_end [s] | overshoot [mm] | forces in box |"
    )
    print("|---|---:|---:|---|---:|---:|---:|---|")
    for name in args.scenarios:
        base = load_scenario(ROOT / "config" / "scenarios" / f"{name}.yaml")
        for rate, margin in args.configs:
            res = run_scenario(replace(base, max_force_rate=rate, blend_margin=margin))
            s = summarize(res)
            sw = "; ".join(
                f"{x['t']:.3f} s {x['from']} → {x['to']}: {x['force_jump_N']:.1f} / "
                f"{x['typical_step_change_N']:.1f}, {x['wrench_error_Ns']:.3f}"
                for x in s["switches"]
            )
            b = s["bounds"]
            print(
                f"| {name} | {rate:g} | {margin:g} | {sw} | {inside_error(res):.3f} | "
                f"{s['t_end_s']:.3f} | {1e3 * s['overshoot_m']:.1f} | "
                f"{b['f_min_N']:.1f}–{b['f_max_N']:.1f} N |"
            )


if __name__ == "__main__":
    main()
