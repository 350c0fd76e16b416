"""``cdpr_replay``: play a recorded bag back onto the ROS graph with its original timing.

The recorded CDR bytes are published as they are (``publisher.publish(bytes)``, no
deserialisation) with the QoS recorded in each channel's ``offered_qos_profiles`` (reliability
and durability; keep_last history with the recorded depth, at least 10, and at least 5000 for
volatile topics so a 2 kHz stream survives a subscriber stalled for 2.5 s; without a recorded
profile: reliable, volatile, keep_last 10).

Timing: message *i* is published at ``t0 + (log_time_i - t_start) / rate`` on the monotonic
clock, ``t_start`` being the bag's first log time plus ``--start-offset`` (so leading silence of
the selected topics is kept, as ``ros2 bag play`` does; with ``--loop`` each pass lasts the bag's
duration). A dedicated thread sleeps until ~0.3 ms before each deadline and spin-waits
the rest, so intervals match the recording to well under a millisecond; another thread reads
the bag ahead (bounded queue) so chunk decompression never stalls the pacing thread.

``/parameter_events`` is **not** replayed by default: replayed events would tell live nodes
(and ``ros2 param`` tools) about parameter changes of nodes that are not running, or that run
with other values now. ``--include-parameter-events`` (or naming the topic in ``--topics``)
replays it anyway.

Pause and resume: publish ``std_msgs/Bool`` on ``/cdpr_replay/pause`` (true = pause) or call
the ``std_srvs/srv/SetBool`` service ``/cdpr_replay/set_paused``. Paused time is not counted:
playback resumes with the original spacing.

Exit codes: 0 done, 1 interrupted or failed, 2 the bag cannot be read (missing, truncated,
corrupt, not a ros2 MCAP; one ``error:`` line on stderr, naming ``bagrecover`` for a
truncated or corrupt file) or bad options. Every chunk is read and its CRC checked before
the first message is published (``--no-crc-check`` skips the CRC).

Usage::

    ros2 run cdpr_control replay bags/cdpr_20250101_120000.mcap --rate 2 --exclude '^/diag'
    python -m cdpr_tools.replay run.mcap --topics /cdpr/platform_state --remap \\
        /cdpr/platform_state:=/sim/platform_state --loop

The node itself (publishers, pacing and reader threads, pause) is
:mod:`cdpr_tools.replay_node`; this module is the command line.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Iterator, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from cdpr_tools.bag import BagError, BagReader
from cdpr_tools.procs import split_ros_args
from cdpr_tools.replay_node import Replay, ReplayOptions, ReplayStats, publisher_qos, select_topics

__all__ = ["Replay", "ReplayOptions", "ReplayStats", "main", "parse_args", "publisher_qos"]


def _remap_pair(text: str) -> tuple[str, str]:
    old, sep, new = text.partition(":=")
    if not sep or not old or not new:
        raise argparse.ArgumentTypeError(f"--remap needs old:=new, got {text!r}")
    return old, new


def _regex(text: str) -> str:
    try:
        re.compile(text)
    except re.error as err:
        raise argparse.ArgumentTypeError(f"--exclude: bad regex {text!r}: {err}") from err
    return text


def _positive(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def build_parser() -> argparse.ArgumentParser:
    """The replay command line (``--ros-args …`` is left to rclpy)."""
    d = ReplayOptions()
    p = argparse.ArgumentParser(prog="replay", description=__doc__.split("\n\n")[0])
    p.add_argument("bag", help="a .mcap file or a rosbag2 directory")
    p.add_argument("--rate", type=_positive, default=d.rate, help="speed factor [1.0]")
    p.add_argument(
        "--start-offset",
        type=float,
        default=0.0,
        metavar="SEC",
        help="start this many seconds into the bag",
    )
    p.add_argument("--loop", action="store_true", help="play again and again")
    p.add_argument(
        "--topics",
        nargs="+",
        default=[],
        metavar="TOPIC",
        help="play only these topics (exact names)",
    )
    p.add_argument(
        "--exclude",
        type=_regex,
        default="",
        metavar="REGEX",
        help="do not play topics matching REGEX (re.search)",
    )
    p.add_argument(
        "--remap",
        type=_remap_pair,
        action="append",
        default=[],
        metavar="OLD:=NEW",
        help="publish a recorded topic under another name",
    )
    p.add_argument(
        "--include-parameter-events",
        action="store_true",
        help="also replay /parameter_events (skipped by default)",
    )
    p.add_argument(
        "--wait-subscribers",
        type=float,
        default=d.wait_subscribers,
        metavar="SEC",
        help="wait up to SEC for a subscriber on every topic [2.0]; 0: don't",
    )
    p.add_argument(
        "--settle",
        type=float,
        default=d.settle,
        metavar="SEC",
        help="extra discovery time after matching [0.25]",
    )
    p.add_argument("--start-paused", action="store_true", help="wait for a resume first")
    p.add_argument(
        "--preload-mb",
        type=float,
        default=d.preload_mb,
        metavar="MB",
        help="read bags up to MB (uncompressed) into memory before playing [1024]; "
        "bigger ones are streamed by a reader thread (less exact timing)",
    )
    p.add_argument(
        "--fifo-priority",
        type=int,
        default=d.fifo_priority,
        metavar="PRIO",
        help="run the pacing thread SCHED_FIFO at PRIO (1..99) if the system allows it "
        "(CAP_SYS_NICE / rtprio limit), else at normal priority [10]; 0: never",
    )
    p.add_argument(
        "--no-crc-check",
        action="store_true",
        help="play chunks whose CRC does not match (they still have to decompress)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress messages")
    return p


def parse_args(argv: Sequence[str]) -> ReplayOptions:
    """Options from ``argv`` (without ROS arguments)."""
    ns = build_parser().parse_args(list(argv))
    return ReplayOptions(
        bag=ns.bag,
        rate=ns.rate,
        start_offset=ns.start_offset,
        loop=ns.loop,
        topics=list(ns.topics),
        exclude=ns.exclude,
        remap=dict(ns.remap),
        include_parameter_events=ns.include_parameter_events,
        wait_subscribers=ns.wait_subscribers,
        settle=ns.settle,
        start_paused=ns.start_paused,
        quiet=ns.quiet,
        preload_mb=ns.preload_mb,
        fifo_priority=ns.fifo_priority,
        no_crc_check=ns.no_crc_check,
    )


def _summary(stats: ReplayStats) -> Iterator[str]:
    total = sum(stats.published.values())
    yield f"replay: published {total} messages in {stats.wall_s:.3f} s"
    for name, c in stats.published.items():
        yield f"replay:   {name}: {c}"
    if total:
        yield (
            f"replay: deadline error p50 {stats.percentile_us(50):.1f} us, "
            f"p99 {stats.percentile_us(99):.1f} us, max {max(stats.late_ns) / 1000.0:.1f} us"
        )


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run cdpr_control replay``."""
    argv = list(sys.argv if args is None else args)
    cli, ros = split_ros_args(argv)
    try:
        opts = parse_args(cli)
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        bag = BagReader(opts.bag, validate_crcs=not opts.no_crc_check)
        try:
            bag.verify()  # a damaged chunk refuses the bag before anything is published
            if not select_topics(bag, opts):
                raise BagError(f"{bag.path}: no topic left to play (check --topics/--exclude)")
        except BagError:
            bag.close()
            raise
    except BagError as err:
        print(f"replay: error: {err}", file=sys.stderr)
        return 2
    sys.setswitchinterval(1e-4)  # the pacing thread must get the GIL back quickly
    rclpy.init(args=argv[:1] + ros)
    node: Replay | None = None
    rc = 1
    try:
        node = Replay(bag, opts)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        missing = node.wait_for_subscribers(executor)
        if missing and opts.wait_subscribers > 0 and not opts.quiet:
            node.get_logger().warning(f"no subscriber on {missing}; playing anyway")
        if not opts.quiet:
            node.get_logger().info(
                f"playing {bag.path} ({bag.message_count} messages, "
                f"{bag.duration_ns / 1e9:.3f} s) at rate {opts.rate}"
            )
        node.start()
        # No timeout: a periodic wake-up would take the GIL from the pacing thread (and, when
        # the OS deschedules this thread meanwhile, for a whole time slice). The pacer's
        # future, a pause message or SIGINT wake the executor.
        executor.spin_until_future_complete(node.done)
        node.stop()
        node.flush()
        rc = 2 if node.error else 0
    except (KeyboardInterrupt, ExternalShutdownException):
        rc = 2 if node is not None and node.error else 0
    except BagError as err:  # preloading read a damaged chunk (e.g. with --no-crc-check)
        print(f"replay: error: {err}", file=sys.stderr)
        rc = 2
    finally:
        if node is not None:
            node.stop()
            for line in _summary(node.stats):
                print(line, flush=True)
            if node.error:
                print(f"replay: error: {node.error}", file=sys.stderr, flush=True)
            node.destroy_node()
        bag.close()
        rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
