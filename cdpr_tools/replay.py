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
not a ros2 MCAP) or bad options.

Usage::

    ros2 run cdpr_control replay bags/cdpr_20250101_120000.mcap --rate 2 --exclude '^/diag'
    python -m cdpr_tools.replay run.mcap --topics /cdpr/platform_state --remap \\
        /cdpr/platform_state:=/sim/platform_state --loop
"""

from __future__ import annotations

import argparse
import gc
import importlib
import os
import queue
import re
import sys
import threading
import time
from array import array
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import Bool

from cdpr_ros_common.topics import PARAMETER_EVENTS, TOPICS
from cdpr_tools.bag import BagError, BagReader, normalize_type_name
from cdpr_tools.procs import split_ros_args

try:
    from std_srvs.srv import SetBool
except ImportError:  # pragma: no cover - std_srvs is part of common_interfaces
    SetBool = None

__all__ = ["Replay", "ReplayOptions", "ReplayStats", "main", "parse_args", "publisher_qos"]

NODE_NAME = "cdpr_replay"
SPIN_WAIT_NS = 300_000  # sleep until this long before a deadline, then spin
VOLATILE_MIN_DEPTH = 5000
PREFETCH_MESSAGES = 20_000
SPECS = {spec.name: spec for spec in TOPICS}
_LOOP = object()  # marker between two passes of --loop
_END = object()


@dataclass
class ReplayOptions:
    """Playback options; each has a CLI option of the same name."""

    bag: str = ""
    rate: float = 1.0
    start_offset: float = 0.0  # s into the bag
    loop: bool = False
    topics: list[str] = field(default_factory=list)  # only these (exact names); [] = all
    exclude: str = ""  # regex (re.search) of topics not to play
    remap: dict[str, str] = field(default_factory=dict)  # recorded name -> published name
    include_parameter_events: bool = False
    wait_subscribers: float = 2.0  # s to wait for a subscriber on every topic
    settle: float = 0.25  # s after matching, for discovery to finish both ways
    start_paused: bool = False
    quiet: bool = False
    preload_mb: float = 1024.0  # read bags up to this size (uncompressed) into memory first
    fifo_priority: int = 10  # >0: pacing thread SCHED_FIFO at this priority, if allowed


@dataclass
class ReplayStats:
    """What a playback did: counts per topic and the deadline error of each publish."""

    published: dict[str, int] = field(default_factory=dict)
    late_ns: array = field(default_factory=lambda: array("q"))
    wall_s: float = 0.0
    loops: int = 0

    def percentile_us(self, q: float) -> float:
        """Deadline error percentile (publish start minus deadline) in µs."""
        if not self.late_ns:
            return 0.0
        s = sorted(self.late_ns)
        return s[min(len(s) - 1, int(q / 100.0 * len(s)))] / 1000.0


def publisher_qos(recorded: Sequence[QoSProfile], fallback_depth: int = 10) -> QoSProfile:
    """The QoS to replay a topic with, from its recorded offered profiles (see module doc).

    ``fallback_depth`` is used when no profile has a keep_last depth (profiles taken from the
    graph report history "unknown", depth 0) -- e.g. the topics.py depth of the topic.
    """
    if not recorded:
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=10,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
    q = recorded[0]
    reliability = q.reliability
    if reliability not in (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT):
        reliability = ReliabilityPolicy.RELIABLE
    if any(p.reliability == ReliabilityPolicy.BEST_EFFORT for p in recorded):
        reliability = ReliabilityPolicy.BEST_EFFORT  # mixed offers: what all subscribers accept
    durability = q.durability
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in recorded)
    durability = DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE
    depths = [p.depth for p in recorded if p.history == HistoryPolicy.KEEP_LAST and p.depth > 0]
    depth = max(depths) if depths else max(1, fallback_depth)
    if durability == DurabilityPolicy.VOLATILE:
        depth = max(depth, VOLATILE_MIN_DEPTH)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability, durability=durability
    )


def _message_class(type_name: str) -> type:
    pkg, ns, name = normalize_type_name(type_name).split("/")
    return getattr(importlib.import_module(f"{pkg}.{ns}"), name)


def select_topics(bag: BagReader, opts: ReplayOptions) -> list[str]:
    """Recorded topics to play, in bag order, after --topics, --exclude and the
    parameter-events rule."""
    names = list(bag.topics)
    if opts.topics:
        unknown = [t for t in opts.topics if t not in bag.topics]
        if unknown:
            raise BagError(f"{bag.path}: topics not in the bag: {unknown} (it has {names})")
        names = [n for n in names if n in opts.topics]
    elif not opts.include_parameter_events:
        names = [n for n in names if n != PARAMETER_EVENTS.name]
    if opts.exclude:
        rx = re.compile(opts.exclude)
        names = [n for n in names if not rx.search(n)]
    return names


class Replay(Node):
    """The ``cdpr_replay`` node: publishers per recorded topic, pause topic and service."""

    def __init__(self, bag: BagReader, opts: ReplayOptions) -> None:
        super().__init__(NODE_NAME)
        self.bag = bag
        self.opts = opts
        self.done: Future = Future()
        self.stats = ReplayStats()
        self._stop = threading.Event()
        self._resumed = threading.Event()
        if not opts.start_paused:
            self._resumed.set()
        self._pub_by_topic: dict[str, Publisher] = {}
        self._index: dict[str, int] = {}
        self._pub_list: list[Publisher] = []
        self._names: list[str] = []
        for name in select_topics(bag, opts):
            info = bag.topics[name]
            try:
                msg_type = _message_class(info.type_name)
            except (ImportError, AttributeError, BagError) as err:
                self.get_logger().warning(f"{name}: type {info.type_name} not installed ({err})")
                continue
            out_name = opts.remap.get(name, name)
            spec = SPECS.get(name)
            qos = publisher_qos(info.qos, spec.qos.depth if spec else 10)
            pub = self.create_publisher(msg_type, out_name, qos)
            self._index[name] = len(self._pub_list)
            self._pub_list.append(pub)
            self._names.append(out_name)
            self._pub_by_topic[name] = pub
        self.create_subscription(Bool, "~/pause", self._on_pause, 10)
        if SetBool is not None:
            self.create_service(SetBool, "~/set_paused", self._on_set_paused)
        self._queue: queue.Queue[Any] | None = queue.Queue(maxsize=PREFETCH_MESSAGES)
        self._preloaded: list[tuple[int, bytes, int]] = []
        self._threads: list[threading.Thread] = []
        self.error: str = ""

    # -- pause ----------------------------------------------------------------------------
    @property
    def paused(self) -> bool:
        """True while playback is paused."""
        return not self._resumed.is_set()

    def set_paused(self, paused: bool) -> None:
        """Pause or resume playback (paused time is not counted)."""
        if paused:
            self._resumed.clear()
        else:
            self._resumed.set()
        if not self.opts.quiet:
            self.get_logger().info("paused" if paused else "resumed")

    def _on_pause(self, msg: Bool) -> None:
        self.set_paused(bool(msg.data))

    def _on_set_paused(self, request: Any, response: Any) -> Any:
        self.set_paused(bool(request.data))
        response.success = True
        response.message = "paused" if request.data else "playing"
        return response

    # -- start ----------------------------------------------------------------------------
    def wait_for_subscribers(self, executor: Any) -> list[str]:
        """Spin until every publisher has a subscriber (bounded); returns topics without."""
        deadline = time.monotonic() + max(0.0, self.opts.wait_subscribers)
        missing = self._without_subscribers()
        while missing and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
            missing = self._without_subscribers()
        if self.opts.settle > 0 and self.opts.wait_subscribers > 0:
            end = time.monotonic() + self.opts.settle
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=max(0.0, min(0.02, end - time.monotonic())))
        return missing

    def _without_subscribers(self) -> list[str]:
        return [
            n
            for n, p in zip(self._names, self._pub_list, strict=True)
            if not p.get_subscription_count()
        ]

    def preload_fits(self) -> bool:
        """True when the bag (uncompressed) is within ``opts.preload_mb``."""
        return self.bag.uncompressed_size <= self.opts.preload_mb * 1e6

    def start(self) -> None:
        """Start the pacing thread (and the reader thread for bags too big to preload).

        A preloaded bag is read completely before the first message is published: reading a
        chunk (decompression, record parsing) in a second thread holds the GIL for long
        enough to delay the pacing thread by milliseconds (measured: p99 ~5 ms streamed vs
        < 1 ms preloaded, 3 x 2 kHz).
        """
        if not self._pub_list:
            self.done.set_result("nothing to play")
            return
        if self.preload_fits():
            self._preloaded = list(self._items())
            self._queue = None
            gc.collect()
            gc.freeze()  # a full collection over the preloaded payloads would take ms
            threads = ((self._pace, "replay-pacer"),)
        else:
            threads = ((self._read_ahead, "replay-reader"), (self._pace, "replay-pacer"))
        for target, name in threads:
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        """Stop playback and join the threads."""
        self._stop.set()
        self._resumed.set()
        for t in self._threads:
            t.join(timeout=2.0)

    # -- reader thread --------------------------------------------------------------------
    def _items(self) -> Iterator[tuple[int, bytes, int]]:
        """(publisher index, payload, log time) of one pass over the selected messages."""
        start = self.bag.start_time_ns + int(self.opts.start_offset * 1e9)
        index = self._index
        for m in self.bag.messages(list(index), start_time_ns=start):
            yield index[m.topic], m.data, m.log_time_ns

    def _source(self) -> Iterator[Any]:
        """What the pacing thread plays: items, ``_LOOP`` between passes, then ``_END``."""
        if self._queue is None:
            while True:
                yield from self._preloaded
                if not self.opts.loop or self._stop.is_set():
                    break
                yield _LOOP
            yield _END
            return
        get = self._queue.get
        while True:
            item = get()
            yield item
            if item is _END:
                return

    def _read_ahead(self) -> None:
        q = self._queue
        stop = self._stop

        def put(item: Any) -> bool:
            while not stop.is_set():
                try:
                    q.put(item, timeout=0.1)
                    return True
                except queue.Full:
                    continue
            return False

        try:
            while not stop.is_set():
                for item in self._items():
                    if not put(item):
                        return
                if not self.opts.loop:
                    break
                put(_LOOP)
        except BagError as err:
            self.error = str(err)
            self.get_logger().error(self.error)
        finally:
            put(_END)

    # -- pacing thread --------------------------------------------------------------------
    def _set_fifo(self) -> None:
        prio = self.opts.fifo_priority
        if prio <= 0:
            return
        try:
            os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO, os.sched_param(prio))
        except (OSError, AttributeError) as err:
            if not self.opts.quiet:
                self.get_logger().info(f"SCHED_FIFO {prio} not allowed ({err}); normal priority")

    def _pace(self) -> None:
        self._set_fifo()
        source = self._source()
        pubs = self._pub_list
        late = self.stats.late_ns
        counts = [0] * len(pubs)
        rate = self.opts.rate
        stop = self._stop
        resumed = self._resumed
        clock = time.perf_counter_ns
        base_bag = self.bag.start_time_ns + int(self.opts.start_offset * 1e9)
        pass_ns = int((self.bag.end_time_ns - base_bag) / rate)  # wall time of one pass
        wall0 = clock()
        base_wall = wall0
        gc_enabled = gc.isenabled()
        gc.disable()  # no collection pauses while playing (the loop makes no cycles)
        try:
            for item in source:
                if stop.is_set() or item is _END:
                    break
                if item is _LOOP:  # the next pass starts where this one's timeline ends
                    self.stats.loops += 1
                    base_wall = max(clock(), base_wall + pass_ns)
                    continue
                idx, data, t_bag = item
                deadline = base_wall + int((t_bag - base_bag) / rate)
                while True:
                    if not resumed.is_set():
                        t_pause = clock()
                        while not resumed.wait(0.1):
                            if stop.is_set():
                                return
                        base_wall += clock() - t_pause
                        deadline = base_wall + int((t_bag - base_bag) / rate)
                    if stop.is_set():
                        return
                    left = deadline - clock()
                    if left > SPIN_WAIT_NS:
                        # sleep in slices so a pause takes effect within 50 ms
                        time.sleep(min(left - SPIN_WAIT_NS, 50_000_000) / 1e9)
                        continue
                    while clock() < deadline:
                        pass
                    break
                if stop.is_set():
                    break
                now = clock()
                pubs[idx].publish(data)
                late.append(now - deadline)
                counts[idx] += 1
        finally:
            if gc_enabled:
                gc.enable()
            self.stats.wall_s = (clock() - wall0) / 1e9
            self.stats.published = {n: c for n, c in zip(self._names, counts, strict=True)}
            if not self.done.done():
                self.done.set_result("stopped" if stop.is_set() else "finished")

    def flush(self, timeout_s: float = 2.0) -> None:
        """Wait (bounded) until reliable subscribers acknowledged everything published."""
        deadline = time.monotonic() + timeout_s
        for pub in self._pub_list:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                pub.wait_for_all_acked(Duration(seconds=left))
            except Exception:  # best effort publishers or a shut-down context
                pass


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
        bag = BagReader(opts.bag)
        if not select_topics(bag, opts):
            raise BagError(f"{bag.path}: no topic left to play (check --topics/--exclude)")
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
        rc = 1 if node.error else 0
    except (KeyboardInterrupt, ExternalShutdownException):
        rc = 1 if node is not None and node.error else 0
    finally:
        if node is not None:
            node.stop()
            for line in _summary(node.stats):
                print(line, flush=True)
            node.destroy_node()
        bag.close()
        rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
