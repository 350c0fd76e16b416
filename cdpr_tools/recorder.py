"""``cdpr_recorder``: record every topic of the stack into a rosbag2-compatible MCAP file.

Subscribes *raw* (serialised CDR bytes, no deserialisation) to every topic of
:data:`cdpr_ros_common.topics.TOPICS` plus any extra ``--topics``, and writes them with
:class:`cdpr_tools.bag.BagWriter` to ``<output_dir>/<prefix>_YYYYmmdd_HHMMSS.mcap``.

- Executor: ``rclpy.experimental.EventsExecutor`` by default (measured here: ~30 µs of CPU per
  message, 15 000 msg/s without loss). It cannot hand a raw callback its message info, so
  ``log_time`` = ``publish_time`` = the callback's wall-clock time. ``--executor single`` uses
  the SingleThreadedExecutor and stores the timestamps as rosbag2 does (``log_time`` = the
  middleware's ``received_timestamp``, ``publish_time`` = the sender's ``source_timestamp``) at
  ~4x the CPU cost (~120 µs per message; it loses messages above ~8 000 msg/s).
- Each channel is registered at its first message with the QoS profiles the publishers offer
  (``get_publishers_info_by_topic``, as rosbag2 records them); topics without messages are
  registered at close with their topics.py QoS, so every topic is in the bag.
- Loss accounting: the setpoint's ``cycle`` and the state's ``step`` are read from the CDR
  bytes of each message (:mod:`cdpr_tools.loss`), the effort arrays counted against the
  setpoint cycles; the final log line and a ``cdpr_loss`` metadata record say per topic how
  many came and how many are missing between them.
- ``fifo_priority`` (parameter or ``--fifo-priority``): SCHED_FIFO for the whole process.
  The rescue YAML sets 20: beside two CPU hogs a normal-priority recorder lost 82 % of the
  setpoints (and its reliable readers' repair traffic slowed the force loop to ~1.1 kHz),
  at 20 none (``bench/bag_load.py``, docs/performance.md).
- A ``cdpr_run`` metadata record holds the parameters of ``/cdpr_force_node`` and
  ``/cdpr_sim_node`` (queried at start through the standard ListParameters/GetParameters
  services, retried while recording until each node answers or ``--param-wait`` passes, then
  a WARN names the node), the recorder options and every ``--meta key=value``. A stop
  before that still writes the record, naming the nodes that had not answered.
  ``/parameter_events`` is recorded, so later parameter changes are in the bag too.
- SIGINT, SIGTERM or ``--duration`` close a valid file (summary and ``rosbag2`` record written).
- Crash-bounded: the header and a first ``cdpr_run`` record are on disk at the start, each
  topic's schema and channel with its first message, and chunks close every
  ``--chunk-duration`` (0.2 s) of data and are flushed (``--fsync``: synced), so a SIGKILL
  loses at most that; ``bagrecover`` turns the killed file into a valid bag.

Usage::

    ros2 run cdpr_control recorder --prefix run --meta operator=anna --duration 60
    python -m cdpr_tools.recorder --output /tmp/x.mcap --topics /chatter:std_msgs/msg/String
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import os
import signal
import socket
import struct
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
import yaml
from rcl_interfaces.msg import ParameterValue
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from cdpr_ros_common import topics as topic_table
from cdpr_ros_common.config_errors import (
    NODE_CONFIG_ERRORS,
    check_unknown_parameters,
    init_or_report,
    report,
)
from cdpr_ros_common.realtime import pin_process, set_fifo
from cdpr_tools.bag import BagError, BagWriter, normalize_type_name
from cdpr_tools.loss import COUNTED, GapCount, paired_missing
from cdpr_tools.procs import split_ros_args

__all__ = ["Recorder", "RecorderOptions", "main", "parse_args"]

NODE_NAME = "cdpr_recorder"
DEFAULT_PARAM_NODES = ("/cdpr_force_node", "/cdpr_sim_node")
# Subscriber history: 2.5 s of a 2 kHz stream may wait in the middleware while the executor
# is busy (chunk compression, parameter queries) without a message being dropped.
SUBSCRIBER_DEPTH = 5000
RESERVED_META_KEYS = frozenset(
    {"parameters", "parameter_nodes_missing", "started_at", "host", "recorder", "topics"}
)


@dataclass
class RecorderOptions:
    """What to record and where; every field has a CLI option of the same name."""

    output_dir: str = "bags"
    prefix: str = "cdpr"
    output: str = ""  # explicit file path; overrides output_dir/prefix
    topics: list[str] = field(default_factory=list)  # extra "name" or "name:pkg/msg/Type"
    duration: float = 0.0  # seconds; 0 = until SIGINT/SIGTERM
    meta: dict[str, str] = field(default_factory=dict)
    discovery_wait: float = 1.0  # s to wait for the graph before the parameter query
    param_nodes: list[str] = field(default_factory=lambda: list(DEFAULT_PARAM_NODES))
    param_timeout: float = 2.0  # s per node and service call (discovery on a loaded host)
    param_wait: float = 30.0  # s: retry nodes that did not answer, for this long in all
    executor: str = "events"  # "events" (cheap) or "single" (middleware timestamps)
    fifo_priority: int = 0  # >0: whole process (executor and DDS threads) SCHED_FIFO
    cpu_affinity: tuple[int, ...] = ()  # CPUs of the whole process; (): all
    compression: str = "zstd"
    chunk_duration: float = 0.2  # s of data per chunk at most (what a SIGKILL can lose)
    fsync: bool = False  # fsync each chunk (power loss), not only flush it to the OS


def _split_topic(arg: str) -> tuple[str, str | None]:
    name, sep, type_name = arg.partition(":")
    if not name.startswith("/"):
        name = "/" + name
    return name, (normalize_type_name(type_name) if sep else None)


def _message_class(type_name: str) -> type:
    pkg, ns, name = normalize_type_name(type_name).split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.{ns}"), name)
    except (ImportError, AttributeError) as err:
        raise BagError(f"message type {type_name} is not importable: {err}") from err


def _request_qos(spec_qos: QoSProfile) -> QoSProfile:
    """The subscriber QoS for a topics.py topic: same policies, deep history."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(spec_qos.depth, SUBSCRIBER_DEPTH),
        reliability=spec_qos.reliability,
        durability=spec_qos.durability,
    )


def _adapted_qos(offers: Sequence[QoSProfile]) -> QoSProfile:
    """rosbag2's ``adapt_request_to_offers``: reliable/transient_local only if all offer it."""
    reliable = bool(offers) and all(q.reliability == ReliabilityPolicy.RELIABLE for q in offers)
    latched = bool(offers) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=SUBSCRIBER_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE
        if reliable or not offers
        else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def default_output_path(output_dir: str, prefix: str, now: dt.datetime | None = None) -> Path:
    """``<output_dir>/<prefix>_YYYYmmdd_HHMMSS.mcap`` (``_1``, ``_2``… if that exists)."""
    stamp = (now or dt.datetime.now()).strftime("%Y%m%d_%H%M%S")
    base = Path(output_dir) / f"{prefix}_{stamp}"
    path, k = base.with_suffix(".mcap"), 1
    while path.exists():
        path, k = Path(f"{base}_{k}.mcap"), k + 1
    return path


class _TopicSink:
    """Raw subscription callback of one topic: registers the channel at the first message."""

    __slots__ = ("_counter", "fallback_qos", "gaps", "name", "node", "type_name", "write")

    def __init__(self, node: Recorder, name: str, type_name: str, fallback_qos: QoSProfile):
        self.node = node
        self.name = name
        self.type_name = type_name
        self.fallback_qos = fallback_qos
        self.write: Callable[..., None] = self._first
        counted = COUNTED.get(normalize_type_name(type_name))
        self._counter = counted[0] if counted else None
        self.gaps: GapCount | None = GapCount(modulus=counted[1]) if counted else None

    def _first(self, data: bytes, info: dict[str, Any] | None = None) -> None:
        self.node.register_topic(self.name)
        self.write = self._write_info if info is not None else self._write_now
        self.write(data, info)

    def _count(self, data: bytes) -> None:
        try:
            self.gaps.feed(self._counter(data))  # type: ignore[misc, union-attr]
        except (struct.error, IndexError):
            self.gaps.unreadable += 1  # type: ignore[union-attr]

    def _write_info(self, data: bytes, info: dict[str, Any]) -> None:
        recv = info["received_timestamp"] or time.time_ns()
        self.node.writer.write(self.name, data, recv, info["source_timestamp"] or recv)
        if self._counter is not None:
            self._count(data)

    def _write_now(self, data: bytes, info: object = None) -> None:
        now = time.time_ns()
        self.node.writer.write(self.name, data, now, now)
        if self._counter is not None:
            self._count(data)

    # rclpy picks the callback signature: two arguments -> it passes the message info.
    def with_info(self, data: bytes, info: dict[str, Any]) -> None:
        self.write(data, info)

    def without_info(self, data: bytes) -> None:
        self.write(data, None)


class Recorder(Node):
    """The ``cdpr_recorder`` node: raw subscriptions feeding one :class:`BagWriter`."""

    def __init__(self, opts: RecorderOptions, *, argv_given: Sequence[str] = ()) -> None:
        super().__init__(NODE_NAME)
        self.opts = self._merge_ros_parameters(opts, set(argv_given))
        if self.opts.fifo_priority > 0 and "fifo_priority" not in set(argv_given):
            # The ROS parameter: every thread there is now (executor, middleware; threads
            # created later inherit it), before the subscriptions match: at normal priority
            # the middleware threads starved beside two CPU hogs and the writers' history
            # overflowed during the start. The --fifo-priority option did it before init.
            tids = [int(t) for t in os.listdir("/proc/self/task")]
            if why := set_fifo(tids, self.opts.fifo_priority):
                self.get_logger().warning(f"fifo_priority: {why}")
        out = (
            Path(self.opts.output)
            if self.opts.output
            else default_output_path(self.opts.output_dir, self.opts.prefix)
        )
        self.writer = BagWriter(
            out,
            compression=self.opts.compression,
            library=NODE_NAME,
            chunk_duration=self.opts.chunk_duration,
            fsync=self.opts.fsync,
        )
        self.path = out
        self.done: Future = Future()
        self._sinks: dict[str, _TopicSink] = {}
        self._pending_extra: list[str] = []
        self._finished = False
        self._params: dict[str, Any] = {}  # node -> parameters, as they answer
        self._param_errors: dict[str, str] = {}  # node -> why its last query failed
        self._metadata_written = False
        self._param_clients: dict[str, tuple[Any, Any]] = {}  # node -> (list, get) clients
        for spec in topic_table.TOPICS:
            self._subscribe(spec.name, spec.type_name, _request_qos(spec.qos), spec.qos)
        for arg in self.opts.topics:
            name, type_name = _split_topic(arg)
            if name in self._sinks:
                continue
            if type_name is None:
                self._pending_extra.append(name)  # type from the graph after discovery
            else:
                self._subscribe_extra(name, type_name)
        # On disk within ms of the start: header (BagWriter) and a first cdpr_run record
        # (no parameters yet; the complete one follows the query and wins: last record).
        self.write_run_metadata({}, ["not queried yet (the recorder stopped first)"], final=False)
        if self.opts.chunk_duration > 0:
            period = min(0.05, self.opts.chunk_duration / 4)
            self._chunk_timer = self.create_timer(period, self._on_chunk_timer)
        if self.opts.duration > 0:
            self._stop_timer = self.create_timer(self.opts.duration, self._on_duration)
        if self.opts.cpu_affinity and (why := pin_process(self.opts.cpu_affinity)):
            self.get_logger().warning(f"cpu_affinity: {why}")
        self.get_logger().info(f"recording {len(self._sinks)} topics to {out}")

    # -- parameters -----------------------------------------------------------------------
    def _merge_ros_parameters(self, opts: RecorderOptions, given: set[str]) -> RecorderOptions:
        """CLI options win; otherwise the ROS parameter (``--ros-args -p``) of the same name."""
        declared = {
            "output_dir": opts.output_dir,
            "prefix": opts.prefix,
            "topics": list(opts.topics) or [""],
            "duration": float(opts.duration),
            # unset (all CPUs) unless given: an empty list would have no parameter type
            "cpu_affinity": list(opts.cpu_affinity) or Parameter.Type.INTEGER_ARRAY,
            "fifo_priority": int(opts.fifo_priority),
        }
        for name, default in declared.items():
            value = self.declare_parameter(name, default).value
            if name in given:
                continue
            if name == "topics":
                value = [v for v in (value or []) if v]
            if name == "cpu_affinity":
                value = tuple(value or ())
            setattr(opts, name, value)
        check_unknown_parameters(self)
        return opts

    # -- subscriptions --------------------------------------------------------------------
    def _subscribe(
        self, name: str, type_name: str, request: QoSProfile, fallback: QoSProfile
    ) -> None:
        sink = _TopicSink(self, name, type_name, fallback)
        callback = sink.with_info if self.opts.executor == "single" else sink.without_info
        self.create_subscription(_message_class(type_name), name, callback, request, raw=True)
        self._sinks[name] = sink

    def _subscribe_extra(self, name: str, type_name: str) -> None:
        offers = [i.qos_profile for i in self.get_publishers_info_by_topic(name)]
        request = _adapted_qos(offers)
        self._subscribe(name, type_name, request, request)

    def subscribe_pending_extra_topics(self) -> list[str]:
        """Subscribe extra topics given without a type, now that the graph is known.

        Returns the names still unknown (no publisher seen); they are not recorded.
        """
        types = dict(self.get_topic_names_and_types())
        unknown = []
        for name in self._pending_extra:
            found = types.get(name)
            if not found:
                unknown.append(name)
                continue
            self._subscribe_extra(name, found[0])
        self._pending_extra = []
        return unknown

    def register_topic(self, name: str) -> None:
        """Create the bag channel of ``name`` with the QoS its publishers offer."""
        if self.writer.has_topic(name):
            return
        sink = self._sinks[name]
        offers = [i.qos_profile for i in self.get_publishers_info_by_topic(name)]
        self.writer.add_topic(name, sink.type_name, offers or [sink.fallback_qos])

    # -- run metadata ---------------------------------------------------------------------
    def start_parameter_capture(self, executor: Any) -> None:
        """Ask ``opts.param_nodes`` for their parameters (ListParameters, GetParameters):
        once at start, waiting up to ``opts.param_timeout`` per call (the starting values,
        as until #18), then, for the nodes that did not answer (not started yet, a loaded
        host), from a 0.5 s timer without blocking the executor until ``opts.param_wait``
        has passed. Then the ``cdpr_run`` record is written, with a WARN per node without
        parameters. (A blocking retry loop could delay the recording: the EventsExecutor's
        spin_once takes one event per call.)"""
        targets = [t if t.startswith("/") else "/" + t for t in self.opts.param_nodes]
        self._param_deadline = time.monotonic() + max(0.0, self.opts.param_wait)
        # Ask the service even if the node name is not in the graph yet: node names arrive
        # later than service endpoints.
        self._param_clients = {
            t: (
                self.create_client(ListParameters, f"{t}/list_parameters"),
                self.create_client(GetParameters, f"{t}/get_parameters"),
            )
            for t in targets
        }
        self._param_sent: dict[str, float] = {}  # node -> when the last request went out
        for target in targets:
            self._first_query(executor, target)
        self._param_timer = self.create_timer(0.5, self._param_tick)
        self._param_tick()

    def _first_query(self, executor: Any, target: str) -> None:
        """The blocking query at start, bounded by ``opts.param_timeout`` per call."""
        timeout = self.opts.param_timeout
        list_client, get_client = self._param_clients[target]
        deadline = time.monotonic() + timeout
        while not list_client.service_is_ready():
            if time.monotonic() > deadline or self.done.done():
                self._param_errors[target] = f"list_parameters not available within {timeout} s"
                return
            executor.spin_once(timeout_sec=0.01)
        names: list[str] = []
        for client, request in (
            (list_client, ListParameters.Request(depth=0)),
            (get_client, None),
        ):
            future = client.call_async(request or GetParameters.Request(names=names))
            # Not spin_until_future_complete: the EventsExecutor's did not return for 50 s
            # while a backlog of messages kept it busy (a recorder beside two CPU hogs never
            # logged "recording"); spin_once takes one event and returns.
            deadline = time.monotonic() + timeout
            while not future.done() and time.monotonic() < deadline and not self.done.done():
                executor.spin_once(timeout_sec=0.01)
            if not future.done():
                client.remove_pending_request(future)
                self._param_errors[target] = f"no answer within {timeout} s"
                return
            if request is not None:
                names = list(future.result().result.names)
        values: list[ParameterValue] = future.result().values
        self._params[target] = {
            n: _plain(parameter_value_to_python(v)) for n, v in zip(names, values, strict=False)
        }

    def _param_tick(self) -> None:
        if self._metadata_written:
            return
        now = time.monotonic()
        timeout = self.opts.param_timeout
        for target, (list_client, _) in self._param_clients.items():
            if target in self._params:
                continue
            sent = self._param_sent.get(target)
            if sent is not None and now - sent < timeout:
                continue  # an answer may still come: a busy recorder takes it late
            if sent is not None:
                self._param_errors[target] = f"no answer within {timeout} s, asked again"
            if not list_client.service_is_ready():
                self._param_errors.setdefault(target, "list_parameters service not available")
                continue
            # Earlier requests stay pending: whichever answer comes first is taken.
            future = list_client.call_async(ListParameters.Request(depth=0))
            future.add_done_callback(lambda f, t=target: self._on_param_names(t, f))
            self._param_sent[target] = now
        if len(self._params) == len(self._param_clients) or now >= self._param_deadline:
            self._finish_parameter_capture(f"within {self.opts.param_wait} s")

    def _on_param_names(self, target: str, future: Any) -> None:
        if future.cancelled() or target in self._params or self._metadata_written:
            return
        names = list(future.result().result.names)
        get_client = self._param_clients[target][1]
        second = get_client.call_async(GetParameters.Request(names=names))
        second.add_done_callback(lambda f: self._on_param_values(target, names, f))

    def _on_param_values(self, target: str, names: list[str], future: Any) -> None:
        if future.cancelled() or target in self._params or self._metadata_written:
            return
        values: list[ParameterValue] = future.result().values
        self._params[target] = {
            n: _plain(parameter_value_to_python(v)) for n, v in zip(names, values, strict=False)
        }
        self._param_errors.pop(target, None)
        self.get_logger().info(f"parameters of {target} stored")
        if len(self._params) == len(self._param_clients):
            self._finish_parameter_capture("")

    def _finish_parameter_capture(self, when: str) -> None:
        """Write the record with what came; WARN for each node without parameters."""
        if self._metadata_written:
            return
        notes = self.missing_notes(when)
        self.write_run_metadata(dict(self._params), notes)
        for note in notes:
            self.get_logger().warning(f"parameters not stored: {note}")
        timer = getattr(self, "_param_timer", None)
        if timer is not None:
            timer.cancel()

    def missing_notes(self, when: str) -> list[str]:
        """One note per parameter node that has not answered yet."""
        return [
            f"{t}: not running, no parameters {when} ({self._param_errors.get(t, 'no answer yet')})"
            for t in self._param_clients
            if t not in self._params
        ]

    def write_run_metadata(
        self, params: dict[str, Any], notes: list[str], final: bool = True
    ) -> None:
        """Store the ``cdpr_run`` metadata record: the final one once (readers take the
        last record); ``final=False``: the placeholder at the start, which a crash leaves."""
        if self._metadata_written:
            return
        self._metadata_written = final
        o = self.opts
        record = {
            "parameters": yaml.safe_dump(params, sort_keys=True, default_flow_style=False),
            "parameter_nodes_missing": "\n".join(notes),
            "started_at": dt.datetime.now(dt.UTC).isoformat(),
            "host": socket.gethostname(),
            "recorder": yaml.safe_dump(
                {
                    "duration": o.duration,
                    "executor": o.executor,
                    "compression": o.compression,
                    "chunk_duration": o.chunk_duration,
                    "fsync": o.fsync,
                    "extra_topics": list(o.topics),
                },
                sort_keys=True,
            ),
            "topics": "\n".join(sorted(self._sinks)),
        }
        record.update(o.meta)
        # A SIGINT in the middle would leave half a record in the chunk: hold it back.
        # (The capture's timer runs in the main thread, where the handler runs.)
        stop_signals = {signal.SIGINT, signal.SIGTERM}
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, stop_signals)
        try:
            self.writer.add_metadata("cdpr_run", record)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)

    def _on_chunk_timer(self) -> None:
        if not self.writer.closed:
            self.writer.poll()

    # -- stopping -------------------------------------------------------------------------
    def _on_duration(self) -> None:
        self._stop_timer.cancel()
        if not self.done.done():
            self.done.set_result("duration")

    def stop(self, reason: str = "stopped") -> None:
        """End the recording loop (thread- and signal-safe enough: sets a future)."""
        if not self.done.done():
            self.done.set_result(reason)

    def drain(self) -> int:
        """Write what the subscriptions received but no callback has taken yet; returns how
        many. Called at the stop, while the context is valid, so that what a publisher sent
        just before (the force node, stopped first) is not left in the reader's queue."""
        taken = 0
        for sub in self.subscriptions:
            sink = self._sinks.get(sub.topic_name)
            if sink is None:
                continue
            with sub.handle:
                while (msg := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
                    sink.write(*msg)
                    taken += 1
        return taken

    def losses(self) -> dict[str, str]:
        """Per counted topic (setpoint cycle, state step): what came and what is missing
        between the first and the last counter received; the effort arrays (one per
        setpoint, no counter of their own) against the setpoint cycles that span."""
        out = {
            name: sink.gaps.summary()
            for name, sink in self._sinks.items()
            if sink.gaps is not None and sink.gaps.received
        }
        setpoints = self._sinks.get(topic_table.SETPOINT.name)
        if topic_table.EFFORT_COMMANDS.name in self._sinks and setpoints and setpoints.gaps:
            got = self.writer.message_counts.get(topic_table.EFFORT_COMMANDS.name, 0)
            missing = paired_missing(got, setpoints.gaps)
            out[topic_table.EFFORT_COMMANDS.name] = (
                f"received {got}, missing {missing} of the setpoint cycles recorded"
            )
        return out

    def finish(self) -> Path:
        """Register message-less topics, store the ``cdpr_loss`` record and close the file;
        idempotent. Returns its path."""
        if self._finished:
            return self.path
        self._finished = True
        try:
            # stopped while waiting for parameter nodes: the record names them
            self._finish_parameter_capture("before the recorder stopped")
            if not self.writer.closed:
                self.writer.add_metadata("cdpr_loss", self.losses())
            for name, sink in self._sinks.items():
                if not self.writer.has_topic(name):
                    try:
                        self.register_topic(name)
                    except Exception:  # context already shut down: no graph queries
                        self.writer.add_topic(name, sink.type_name, [sink.fallback_qos])
        finally:
            self.writer.close()
        return self.path


def _plain(value: Any) -> Any:
    """Parameter values as YAML-friendly Python (arrays -> lists)."""
    if isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
        return [_plain(v) for v in list(value)]
    return value


def _meta_pair(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"--meta needs key=value, got {text!r}")
    if key in RESERVED_META_KEYS:
        raise argparse.ArgumentTypeError(f"--meta key {key!r} is reserved")
    return key, value


def build_parser() -> argparse.ArgumentParser:
    """The recorder's command line (``--ros-args …`` is left to rclpy)."""
    d = RecorderOptions()
    p = argparse.ArgumentParser(prog="recorder", description=__doc__.split("\n\n")[0])
    p.add_argument("--output-dir", default=d.output_dir, help="directory of the bag [bags]")
    p.add_argument("--prefix", default=d.prefix, help="file name prefix [cdpr]")
    p.add_argument("-o", "--output", default="", help="exact output file (overrides the above)")
    p.add_argument(
        "--topics",
        nargs="+",
        default=[],
        metavar="NAME[:TYPE]",
        help="extra topics besides topics.TOPICS; without :pkg/msg/Type the type is looked up "
        "on the graph after --discovery-wait",
    )
    p.add_argument("--duration", type=float, default=0.0, help="stop after SEC seconds [0=never]")
    p.add_argument(
        "--meta", type=_meta_pair, action="append", default=[], metavar="KEY=VALUE",
        help="stored in the cdpr_run metadata record (repeatable)",
    )  # fmt: skip
    p.add_argument("--discovery-wait", type=float, default=d.discovery_wait, metavar="SEC")
    p.add_argument("--param-nodes", nargs="*", default=list(DEFAULT_PARAM_NODES), metavar="NODE")
    p.add_argument("--param-timeout", type=float, default=d.param_timeout, metavar="SEC")
    p.add_argument(
        "--param-wait", type=float, default=d.param_wait, metavar="SEC",
        help="ask parameter nodes that did not answer again for this long, then warn",
    )  # fmt: skip
    p.add_argument("--executor", choices=("single", "events"), default=d.executor)
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default=d.compression)
    p.add_argument(
        "--chunk-duration",
        type=float,
        default=d.chunk_duration,
        metavar="SEC",
        help="close a chunk after SEC s of data: the most a killed recorder loses [0.2]; "
        "0: by size only (1 MiB)",
    )
    p.add_argument(
        "--fsync",
        action="store_true",
        help="fsync every chunk to the disk (survives power loss; costs a sync per chunk)",
    )
    p.add_argument(
        "--cpu-affinity",
        type=int,
        nargs="*",
        default=list(d.cpu_affinity),
        metavar="CPU",
        help="pin the recorder's threads to these CPUs (also the ROS parameter cpu_affinity) [all]",
    )
    p.add_argument(
        "--fifo-priority",
        type=int,
        default=d.fifo_priority,
        metavar="PRIO",
        help="run the recorder (executor and DDS threads) SCHED_FIFO at PRIO, if allowed, so "
        "a loaded machine cannot stall it (also the ROS parameter fifo_priority) [0=off]",
    )
    return p


def parse_args(argv: Sequence[str]) -> tuple[RecorderOptions, set[str]]:
    """Options from ``argv`` (without ROS arguments) and the names of those given explicitly."""
    ns = build_parser().parse_args(list(argv))
    given = {a[2:].split("=")[0].replace("-", "_") for a in argv if a.startswith("--")}
    opts = RecorderOptions(
        output_dir=ns.output_dir,
        prefix=ns.prefix,
        output=ns.output,
        topics=list(ns.topics),
        duration=ns.duration,
        meta=dict(ns.meta),
        discovery_wait=ns.discovery_wait,
        param_nodes=list(ns.param_nodes),
        param_timeout=ns.param_timeout,
        param_wait=ns.param_wait,
        executor=ns.executor,
        compression=ns.compression,
        chunk_duration=ns.chunk_duration,
        fsync=ns.fsync,
        fifo_priority=ns.fifo_priority,
        cpu_affinity=tuple(ns.cpu_affinity),
    )
    return opts, given


def _make_executor(kind: str) -> Any:
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    return SingleThreadedExecutor()


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run cdpr_control recorder``."""
    argv = list(sys.argv if args is None else args)
    cli, ros = split_ros_args(argv)
    try:
        opts, given = parse_args(cli)
    except SystemExit as exc:
        return int(exc.code or 0)
    if opts.fifo_priority > 0:
        # before rclpy.init: the middleware threads created later inherit the policy
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(opts.fifo_priority))
        except (OSError, AttributeError) as err:
            print(f"recorder: SCHED_FIFO not allowed ({err}); normal priority", file=sys.stderr)
    # SIGINT/SIGTERM raise KeyboardInterrupt in the main thread until the node exists, then
    # end the (bounded) spins, instead of rclpy's handler shutting the context down: drain()
    # still needs it.
    rc = init_or_report(NODE_NAME, argv[:1] + ros, signal_handler_options=SignalHandlerOptions.NO)
    if rc:  # a params file rcl could not read or parse: exit 2, one line
        return rc
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    node: Recorder | None = None
    try:
        try:
            node = Recorder(opts, argv_given=given)
        except NODE_CONFIG_ERRORS as err:  # a bad parameter: exit 2, one line
            return report(NODE_NAME, err, argv)
        # From here a stop signal only ends the loop: a KeyboardInterrupt raised inside a
        # callback could cut a chunk in half (mcap counts it, its index is never written:
        # a SIGINT beside two CPU hogs lost 593 of 7609 setpoints from the file's index).
        stopping = node

        def _on_stop_signal(signum: int, _frame: object) -> None:
            stopping.stop(signal.Signals(signum).name)

        signal.signal(signal.SIGINT, _on_stop_signal)
        signal.signal(signal.SIGTERM, _on_stop_signal)
        executor = _make_executor(node.opts.executor)
        executor.add_node(node)
        deadline = time.monotonic() + max(0.0, node.opts.discovery_wait)
        while time.monotonic() < deadline and not node.done.done():
            executor.spin_once(timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))
        unknown = node.subscribe_pending_extra_topics()
        for name in unknown:
            node.get_logger().warning(f"{name}: no publisher, type unknown; not recorded")
        node.start_parameter_capture(executor)
        node.get_logger().info("recording")
        # Bounded spins: a signal that shuts the context down must end the loop even when no
        # callback returns control to Python (EventsExecutor).
        while not node.done.done() and node.context.ok():
            executor.spin_until_future_complete(node.done, timeout_sec=0.2)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BagError as err:
        print(f"recorder: {err}", file=sys.stderr)
        rc = 2
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if node is not None:
            drained = node.drain() if node.context.ok() else 0
            path = node.finish()
            counts = node.writer.message_counts
            lost = "; ".join(f"{t}: {v}" for t, v in node.losses().items()) or "none counted"
            print(
                f"recorder: wrote {sum(counts.values())} messages to {path} "
                f"({drained} taken at the stop); {lost}",
                flush=True,
            )
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
