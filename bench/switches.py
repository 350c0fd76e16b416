"""Issue #16 measurement: force jumps at the method switches with and without the
force-rate limit (and the exact feasibility fallback), on the r = 1, r = 2 and IPAnema 1
rescues of config/scenarios/. Prints one markdown table (docs/results.md, "Switches").

Per run: each switch's largest per-cycle |df| beside the median of its 20 neighbouring
cycles, the wrench error integrated over the switch (10 steps before to 50 after), and the
rescue outcome (t_end, overshoot).

Run: .venv/bin/python bench/switches.py [--rates 0 2000]
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from cdpr_tools.scenario.config import load_scenario
from cdpr_tools.scenario.metrics import summarize
from cdpr_tools.scenario.run import run_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ("r1_rescue", "r2_rescue", "ipanema1_rescue")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--rates", type=float, nargs="+", default=[0.0, 2000.0], help="N/s")
    ap.add_argument("--no-fallback", action="store_true", help="also run exact_fallback off")
    args = ap.parse_args()
    print(
        "| scenario | max_force_rate [N/s] | exact fallback | switches (from → to: largest "
        "step / neighbours' median [N], wrench error [N s]) | t_end [s] | overshoot [mm] |"
    )
    print("|---|---:|---|---|---:|---:|")
    fallbacks = (True, False) if args.no_fallback else (True,)
    for name in SCENARIOS:
        base = load_scenario(ROOT / "config" / "scenarios" / f"{name}.yaml")
        for fb in fallbacks:
            for rate in args.rates:
                s = summarize(run_scenario(replace(base, max_force_rate=rate, exact_fallback=fb)))
                sw = "; ".join(
                    f"{x['t']:.3f} s {x['from']} → {x['to']}: {x['force_jump_N']:.1f} / "
                    f"{x['typical_step_change_N']:.1f}, {x['wrench_error_Ns']:.3f}"
                    for x in s["switches"]
                )
                print(
                    f"| {name} | {rate:g} | {'on' if fb else 'off'} | {sw} | "
                    f"{s['t_end_s']:.3f} | {1e3 * s['overshoot_m']:.1f} |"
                )


if __name__ == "__main__":
    main()
