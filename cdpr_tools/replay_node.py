"""The ``cdpr_replay`` node: a publisher per recorded topic, the pacing (and reader) thread,
pause and resume. Timing, QoS and the parameter-events rule: :mod:`cdpr_tools.replay`, which
is also the command line.
"""

from __future__ import annotations

import gc
import importlib
import os
import queue
import re
import threading
import time
from array import array
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import Bool

from cdpr_ros_common.topics import PARAMETER_EVENTS, TOPICS
from cdpr_tools.bag import BagError, BagReader, normalize_type_name

try:
    from std_srvs.srv import SetBool
except ImportError:  # pragma: no cover - std_srvs is part of common_interfaces
    SetBool = None

__all__ = [
    "NODE_NAME",
    "Replay",
    "ReplayOptions",
    "ReplayStats",
    "publisher_qos",
    "select_topics",
]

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
    no_crc_check: bool = False  # skip the chunk CRC check (chunks must still decompress)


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
