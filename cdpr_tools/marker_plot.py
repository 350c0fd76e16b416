"""Render the recorded ``/cdpr/markers`` of a bag as a top view (x-y) with matplotlib.

    python -m cdpr_tools.marker_plot BAG OUT.png [--at 0.05 0.3 2.0]

Each panel is the marker array nearest to that many seconds after the first setpoint that
left the hold: the markers' own points and colours (cables by tension, the broken one
dashed grey, the platform, the goal, the wrench arrows). A matplotlib rendering of the
markers, not a screenshot of RViz or Foxglove.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from rclpy.serialization import deserialize_message
from visualization_msgs.msg import Marker, MarkerArray

from cdpr_ros_common.topics import MARKERS, STATE
from cdpr_tools.bag import BagReader

__all__ = ["draw_markers", "main", "render"]


def draw_markers(ax: plt.Axes, arr: MarkerArray) -> None:
    """Draw one MarkerArray's x-y projection on ``ax``."""
    for mk in arr.markers:
        c = (mk.color.r, mk.color.g, mk.color.b, mk.color.a)
        xs, ys = [p.x for p in mk.points], [p.y for p in mk.points]
        if mk.type == Marker.LINE_STRIP:
            ax.plot(xs, ys, color=c, lw=1.5)
        elif mk.type == Marker.LINE_LIST:
            for k in range(0, len(xs) - 1, 2):
                ax.plot(xs[k : k + 2], ys[k : k + 2], color=c, lw=3 if len(xs) == 2 else 1.5)
        elif mk.type == Marker.SPHERE_LIST:
            ax.scatter(xs, ys, color=c, s=30, zorder=3)
        elif mk.type == Marker.SPHERE:
            ax.scatter([mk.pose.position.x], [mk.pose.position.y], color=c, s=80, zorder=4)
        elif mk.type == Marker.ARROW and len(xs) == 2:
            ax.annotate("", (xs[1], ys[1]), (xs[0], ys[0]),
                        arrowprops={"arrowstyle": "->", "color": c, "lw": 2})  # fmt: skip


def render(bag_path: Path, out: Path, at: list[float]) -> Path:
    """Write a PNG of the marker arrays nearest to ``at`` seconds after the motion start."""
    arrays: list[tuple[int, MarkerArray]] = []
    start = None
    with BagReader(bag_path) as bag:
        for m in bag.messages([MARKERS.name, STATE.name]):
            if m.topic == STATE.name:
                if start is None and m.data:
                    state = deserialize_message(m.data, _state_type())
                    if state.command_age >= 0.0:  # the first step that applied a setpoint
                        start = m.log_time_ns
                continue
            arrays.append((m.log_time_ns, deserialize_message(m.data, MarkerArray)))
    if not arrays:
        raise SystemExit(f"{bag_path}: no {MARKERS.name} messages")
    t0 = start if start is not None else arrays[0][0]
    fig, axes = plt.subplots(1, len(at), figsize=(4.2 * len(at), 4.2), squeeze=False)
    for ax, t in zip(axes[0], at, strict=True):
        ts, arr = min(arrays, key=lambda a: abs(a[0] - t0 - t * 1e9))
        draw_markers(ax, arr)
        ax.set_title(f"t = {(ts - t0) * 1e-9:.2f} s")
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    fig.suptitle(f"{MARKERS.name} from {bag_path.name} (matplotlib rendering, top view)")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def _state_type() -> type:
    from cdpr_msgs.msg import PlatformState

    return PlatformState


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="marker_plot", description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--at", type=float, nargs="+", default=[0.05, 0.3, 2.0], metavar="S")
    args = ap.parse_args(argv)
    print(render(args.bag, args.out, args.at))
    return 0


if __name__ == "__main__":
    sys.exit(main())
