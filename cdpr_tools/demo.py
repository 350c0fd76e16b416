"""The cable-break rescue demo (the README's main command).

Starts sim_node, force_node and the recorder as separate processes over localhost DDS on a
domain of their own, runs the paper's r = 2 rescue (section 4.3: four cables after the
top-left one broke, start outside the workspace, goal inside), stops by itself and leaves a
bag, a Fig. 6-like PNG and a printed summary.

``--cell`` runs the same rescue on the ros2_control cell interface (issue #15): the sim
publishes /joint_states and takes /winch_effort_controller/commands through its drive
model; the force node estimates the pose by forward kinematics and detects the break
itself. The sim's PlatformState and break event are only recorded, as ground truth.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import yaml

from cdpr_tools.procs import ROOT, NodeProcess, free_domain_id
from cdpr_tools.run_analysis import (
    cell_summary,
    format_cell_summary,
    format_summary,
    load_run,
    plot_fig6,
    summarize,
)

# The force node on /joint_states with its own detector: no state and no break from the sim.
CELL_FORCE_ARGS = ["-p", "state_source:=joint_states", "-p", "break_source:=detector"]
# The break 10 ms into the motion, with the controller running: the rescue YAML breaks the
# cable at motion time 0, while the sim still holds the platform and the force node may not
# be listening yet, so a detection latency would measure the start-up, not the detector.
CELL_SIM_ARGS = ["-p", "interface:=cell", "-p", "break_time:=0.01"]


def run_demo(
    params_file: Path,
    out_dir: Path,
    bag_prefix: str,
    domain_id: int,
    timeout_s: float = 60.0,
    bag_name: str = "",
    cell: bool = False,
) -> tuple[Path, dict]:
    """Run the three nodes until the simulator ends; return the bag path and the summary.

    The bag is ``<bag_prefix>_<timestamp>.mcap``, or ``<bag_name>.mcap``: recorded under its
    final name, so that its rosbag2 record and the plot title name it (never rename a bag).
    """
    params = yaml.safe_load(params_file.read_text())
    fp = params["cdpr_force_node"]["ros__parameters"]
    bag_dir = out_dir
    stamp = time.strftime("%Y%m%d_%H%M%S")
    bag = bag_dir / f"{bag_name or f'{bag_prefix}_{stamp}'}.mcap"
    if bag_name:
        bag.unlink(missing_ok=True)  # the recorder refuses to overwrite
    log_dir = out_dir / f"logs_{stamp}"
    ros_args = ["--ros-args", "--params-file", str(params_file)]
    # The cell interface by parameters, so any params file can run either way.
    force_args = ros_args + (CELL_FORCE_ARGS if cell else [])
    sim_cell = CELL_SIM_ARGS if cell else []
    # The force node first, so the recorder finds it and stores its parameters; the sim
    # holds the platform until both listen (wait_for_subscribers) and a real setpoint comes.
    force = NodeProcess("force_node", force_args, domain_id, log_dir)
    time.sleep(1.0)
    recorder = NodeProcess(
        "recorder",
        [
            "-o",
            str(bag),
            "--discovery-wait",
            "2.5",
            "--meta",
            f"params_file={params_file.name}",
            *ros_args,
        ],
        domain_id,
        log_dir,
    )
    viz = NodeProcess("viz_node", ros_args, domain_id, log_dir)  # markers, into the bag
    time.sleep(3.5)  # the recorder's discovery wait and parameter query
    # The sim's listeners: the YAML counts force node + recorder; the viz node subscribes to
    # the states too and must not stand in for the recorder (in cell mode the sim counts the
    # /joint_states readers, which the viz node is not).
    listeners = int(params["cdpr_sim_node"]["ros__parameters"].get("wait_for_subscribers", 0))
    sim_args = [
        *ros_args,
        *sim_cell,
        "-p",
        f"wait_for_subscribers:={listeners + 1 if listeners and not cell else listeners}",
    ]
    sim = NodeProcess("sim_node", sim_args, domain_id, log_dir)
    try:
        if sim.wait(timeout_s) is None:
            raise RuntimeError(f"sim_node did not finish in {timeout_s} s; see {sim.log_path}")
        time.sleep(0.3)  # last setpoints reach the recorder
    finally:
        for p in (sim, force, viz, recorder):
            code = p.stop()
            if code not in (0, -2, 130):
                print(f"warning: {p.name} exited with {code}; log: {p.log_path}", file=sys.stderr)
    run = load_run(bag)
    summary = summarize(run, fp["goal_pose"], fp["f_min"], fp["f_max"])
    png = bag.with_suffix(".png")
    plot_fig6(
        run,
        png,
        fp["goal_pose"],
        fp["f_min"],
        fp["f_max"],
        title=f"{fp['robot_file']} rescue, {fp['method']}, p = {fp['p']:g} ({bag.name})",
    )
    summary["bag"], summary["plot"], summary["counts"] = str(bag), str(png), run.counts
    if cell:
        summary["cell"] = cell_summary(bag, run)
    return bag, summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--params",
        type=Path,
        default=ROOT / "config/params/paper_r2_rescue.yaml",
        help="params YAML of the nodes (default: the paper's r = 2 rescue)",
    )
    ap.add_argument(
        "--cell",
        action="store_true",
        help="run on the cell interface: /joint_states in, forward kinematics, the force "
        "node's own break detector (sets the nodes' interface parameters on the command line)",
    )
    ap.add_argument("--out", type=Path, default=ROOT / "bags", help="bag/plot directory")
    ap.add_argument("--prefix", default="rescue_r2", help="bag file name prefix")
    ap.add_argument(
        "--name",
        default="",
        help="exact bag file name without .mcap, e.g. sample_rescue_r2 for the committed "
        "sample (an existing one is replaced) [<prefix>_<timestamp>]",
    )
    ap.add_argument("--domain-id", type=int, default=0, help="ROS_DOMAIN_ID (0: pick one)")
    args = ap.parse_args(argv)
    if args.cell and args.prefix == "rescue_r2":
        args.prefix = f"{args.params.stem}_cell"
    domain = args.domain_id or free_domain_id()
    print(f"demo: nodes on ROS_DOMAIN_ID={domain}, localhost discovery only")
    _bag, summary = run_demo(
        args.params.resolve(),
        args.out.resolve(),
        args.prefix,
        domain,
        bag_name=args.name,
        cell=args.cell,
    )
    print(format_summary(summary))
    cell = summary.get("cell")
    if cell:
        print(format_cell_summary(cell))
    print(f"bag  : {summary['bag']}")
    print(f"plot : {summary['plot']}")
    print("messages per topic: " + json.dumps(summary["counts"]))
    ok = summary["forces_within_limits"] and summary["final_distance_m"] < 0.01
    if cell:  # the detector must have found the break, and nothing else
        ok = ok and cell["break_detected_s"] <= 0.005 and not cell["false_detections"]
    print("result: platform rescued" if ok else "result: NOT rescued")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
