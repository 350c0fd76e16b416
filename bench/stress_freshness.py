"""Freshness stress: the r = 2 rescue held at the goal for --seconds while slow extra
subscribers come and go, beside CPU hogs (the 0.3.2 backlog issue, run by hand).

Starts force_node, recorder and sim_node (config/params/paper_r2_rescue.yaml) on a
localhost-only domain of their own, --hogs CPU-bound processes (`while True: pass`) and up
to --echoers extra subscriber processes at a time: plain rclpy nodes reading
/cdpr/winch_setpoint and /cdpr/platform_state with reliable, volatile QoS (depth 10 as
`ros2 topic echo`, or 2000) and a slow callback (str(msg), as echo formats each message,
plus a 1-5 ms sleep or none). The first ones come 0-20 s after the motion started; each
lives 2-20 s, may be SIGSTOPped for 0.5-2 s (the stalled reader whose reliable history once
fed the sim ~1 s old setpoints), is detached with SIGKILL or SIGINT, and its slot is free
again 2-20 s later (echo_events.log: when, which). The sim waits for three state
subscribers (wait_for_subscribers 3: force node, recorder and the monitor).

The stress lasts --seconds of wall time from the sim's start (its max_duration is set to
the same: the rescue, then holding the goal), then every process is stopped with SIGINT;
below real time (the lockstep waits for a late controller) the motion time reached is
shorter: it is reported with the sim's pace.

Measures, live (a monitor in this process: best-effort states, reliable /diagnostics) and
from the recorder's bag (every state it got): the largest age (command_age) of an applied
setpoint (drive_state ACTIVE); violations: ACTIVE states whose setpoint is older than
max_command_age with no ERROR status of the sim within --error-window s (by construction
such a setpoint is never applied: the watchdog's fault reaction, reported as ERROR, takes
over); FAULT states, their episodes, the longest one, and how many episodes were active
at an ERROR status (a status is a 1 s snapshot: most episodes are shorter and show only in
the watchdog_faults counter and the sim's log); the WARN/ERROR statuses of both nodes
(messages deduplicated, digits as #) and the longest silence of each node's /diagnostics
(by their stamps; a node silent for --silent s after its first status gets its thread
stacks dumped into the log directory: /proc, and gdb, which pauses it for seconds); the
platform's largest distance from the goal after settling (first within --settle-tol of the
goal after --settle-after s of motion); its x/y range against the workspace box
[0, 1] x [0, 1]; messages lost at the recorder (gaps in the step and cycle counters); the
sim's final counts (lockstep timeouts, stale setpoints, watchdog faults). States and
statuses are matched by the sim's step counter (the status value `steps`), not by receive
times: the recorder may lag seconds behind under load.

Acceptance (exit 1 otherwise): no violation and the platform always inside the box.

Run: .venv/bin/python bench/stress_freshness.py [--seconds 600] [--hogs 2] [--echoers 3]
     [--seed N] [--keep DIR]  (the bag and node logs stay in DIR)
     .venv/bin/python bench/stress_freshness.py --analyse DIR/stress_<stamp>.mcap
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml

from cdpr_tools.procs import ROOT, NodeProcess, free_domain_id, ros_env

PARAMS = ROOT / "config/params/paper_r2_rescue.yaml"
STATE_TOPIC = "/cdpr/platform_state"
SETPOINT_TOPIC = "/cdpr/winch_setpoint"
DIAG_TOPIC = "/diagnostics"
SIM_STATUS = "cdpr_sim_node: drives"
FORCE_STATUS = "cdpr_force_node: control loop"
STATUS_OF = {"sim_node": SIM_STATUS, "force_node": FORCE_STATUS}
BOX = ((0.0, 1.0), (0.0, 1.0))  # the workspace box [m]: x range, y range
ACTIVE, FAULT = 1, 2  # PlatformState.DRIVE_ACTIVE, DRIVE_FAULT
OK, WARN, ERROR = 0, 1, 2  # DiagnosticStatus levels (bytes in rclpy)
LEVELS = ("OK", "WARN", "ERROR", "STALE")
_DIGITS = re.compile(r"\d+(\.\d+)?")
_SIM_FINAL = re.compile(
    r"stopped after (?P<steps>\d+) steps;.*?max (?P<late_max>\d+) us.*?"
    r"(?P<waits>\d+) lockstep waits, (?P<timeouts>\d+) lockstep timeouts, "
    r"(?P<stale>\d+) stale setpoints, (?P<older>\d+) out of order, "
    r"(?P<faults>\d+) watchdog faults"
)


# ------------------------------------------------------------------ extra subscriber


def echoer(depth: int, sleep_s: float) -> None:
    """An extra subscriber process (`--echoer`): a plain rclpy node, reliable QoS, a slow
    callback on the setpoints and the states; runs until SIGINT (or SIGKILL)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    from cdpr_msgs.msg import PlatformState, WinchSetpoint

    stop = threading.Event()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, lambda *_: stop.set())  # exit as echo does, quietly
    node = rclpy.create_node(f"stress_echo_{os.getpid()}")
    qos = QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )
    count = [0]

    def slow(msg: Any) -> None:
        count[0] += len(str(msg))  # what `ros2 topic echo` does with each message, roughly
        if sleep_s > 0.0:
            time.sleep(sleep_s)

    node.create_subscription(PlatformState, STATE_TOPIC, slow, qos)
    node.create_subscription(WinchSetpoint, SETPOINT_TOPIC, slow, qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    while not stop.is_set():
        executor.spin_once(timeout_sec=0.1)
    node.destroy_node()
    rclpy.try_shutdown()


@dataclass
class Echoer:
    """One extra subscriber slot: detached, attached, or stalled (SIGSTOP)."""

    slot: int
    proc: subprocess.Popen[bytes] | None = None
    next_event: float = 0.0  # time.monotonic() of this slot's next action
    detach_at: float = 0.0
    stall_at: float = math.inf
    cont_at: float = math.inf


@dataclass
class EchoStats:
    attached: int = 0
    sigkill: int = 0
    sigint: int = 0
    stalls: int = 0
    stall_s: float = 0.0
    max_live: int = 0
    kinds: Counter[str] = field(default_factory=Counter)


class EchoScheduler:
    """Attaches and detaches up to ``n`` echoer processes at random (see the docstring);
    every action goes to ``log_dir/echo_events.log`` with its wall-clock time (to match
    the nodes' log lines)."""

    def __init__(self, n: int, domain: int, log_dir: Path, rng: random.Random) -> None:
        self.rng = rng
        self.env = ros_env(domain)
        self.log_dir = log_dir
        self.events: IO[str] = open(log_dir / "echo_events.log", "w")
        now = time.monotonic()
        self.slots = [Echoer(i, next_event=now + rng.uniform(0.0, 20.0)) for i in range(n)]
        self.stats = EchoStats()

    def _event(self, e: Echoer, what: str) -> None:
        pid = e.proc.pid if e.proc is not None else 0
        self.events.write(f"{time.time():.3f} slot {e.slot} pid {pid}: {what}\n")
        self.events.flush()

    def _attach(self, e: Echoer, now: float) -> None:
        depth = self.rng.choice((10, 10, 2000))
        sleep_s = self.rng.choice((0.0, 0.001, 0.002, 0.005))
        log = open(self.log_dir / f"echoer{e.slot}.log", "ab")
        cmd = [sys.executable, str(Path(__file__).resolve()), "--echoer", str(depth), str(sleep_s)]
        e.proc = subprocess.Popen(
            cmd, env=self.env, stdout=subprocess.DEVNULL, stderr=log, start_new_session=True
        )
        log.close()  # the child has its own descriptor
        life = self.rng.uniform(2.0, 20.0)
        e.detach_at = now + life
        e.stall_at = now + self.rng.uniform(1.0, life) if self.rng.random() < 0.5 else math.inf
        e.cont_at = math.inf
        kind = f"depth {depth}, sleep {sleep_s * 1e3:.0f} ms"
        self.stats.attached += 1
        self.stats.kinds[kind] += 1
        self._event(e, f"attach ({kind}, for {life:.1f} s)")

    def _detach(self, e: Echoer, now: float) -> None:
        assert e.proc is not None
        if e.cont_at < math.inf:  # a stopped process gets SIGCONT first
            os.kill(e.proc.pid, signal.SIGCONT)
        if self.rng.random() < 0.5:
            self._event(e, "SIGKILL")
            e.proc.kill()
            self.stats.sigkill += 1
        else:
            self._event(e, "SIGINT")
            e.proc.send_signal(signal.SIGINT)
            self.stats.sigint += 1
            try:
                e.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self._event(e, "SIGINT ignored for 5 s: SIGKILL")
                e.proc.kill()
        e.proc.wait(5.0)
        if e.proc.returncode not in (0, -signal.SIGKILL):
            self._event(e, f"exit code {e.proc.returncode}")
        e.proc = None
        e.stall_at = e.cont_at = math.inf
        e.next_event = now + self.rng.uniform(2.0, 20.0)

    def tick(self) -> None:
        """Do the actions that are due (call every ~50 ms)."""
        now = time.monotonic()
        for e in self.slots:
            if e.proc is None:
                if now >= e.next_event:
                    self._attach(e, now)
                continue
            if now >= e.cont_at:
                os.kill(e.proc.pid, signal.SIGCONT)
                self._event(e, "SIGCONT")
                e.cont_at = math.inf
            if now >= e.stall_at:
                stall = self.rng.uniform(0.5, 2.0)
                os.kill(e.proc.pid, signal.SIGSTOP)
                self._event(e, f"SIGSTOP for {stall:.2f} s")
                e.stall_at, e.cont_at = math.inf, now + stall
                e.detach_at = max(e.detach_at, e.cont_at + 0.5)
                self.stats.stalls += 1
                self.stats.stall_s += stall
            if now >= e.detach_at:
                self._detach(e, now)
        live = sum(e.proc is not None for e in self.slots)
        self.stats.max_live = max(self.stats.max_live, live)

    def stop(self) -> None:
        for e in self.slots:
            if e.proc is not None:
                if e.cont_at < math.inf:
                    os.kill(e.proc.pid, signal.SIGCONT)
                self._event(e, "SIGKILL (end of the run)")
                e.proc.kill()
                e.proc.wait(5.0)
                e.proc = None
        if not self.events.closed:
            self.events.close()


# ------------------------------------------------------------------ figures


@dataclass
class Figures:
    """What one source (the live monitor or the bag) saw of the states and statuses.

    ``t``: receive time [s] (monitor: time.monotonic(); bag: the recorder's log time), only
    for the pace; states and statuses are matched by the sim's step counter."""

    goal: tuple[float, float]
    max_age: float
    step_size: float
    settle_after: float
    settle_tol: float
    states: int = 0
    active: int = 0
    max_active_age: float = -1.0
    over_age: list[tuple[int, float]] = field(default_factory=list)  # (step, age) ACTIVE
    fault_states: int = 0
    fault_episodes: list[list[int]] = field(default_factory=list)  # [first, last step]
    in_fault: bool = False
    motion_start_ns: int | None = None
    first: tuple[float, int] | None = None  # (t, stamp) of the first and the last state
    last: tuple[float, int] = (0.0, 0)
    settled_at: float | None = None  # motion time [s]
    max_dist_settled: float = 0.0
    final_dist: float = math.nan
    xmin: float = math.inf
    xmax: float = -math.inf
    ymin: float = math.inf
    ymax: float = -math.inf
    sim_errors: list[int] = field(default_factory=list)  # `steps` of the sim's ERROR statuses
    statuses: Counter[tuple[str, int]] = field(default_factory=Counter)
    messages: dict[tuple[str, int, str], tuple[int, str]] = field(default_factory=dict)
    sim_max_window_age: float = 0.0
    stamps: dict[str, list[float]] = field(default_factory=dict)  # status name -> stamps [s]
    end: float | None = None  # the nodes' stop (wall clock): silence until then counts too

    def state(
        self, t: float, step: int, stamp_ns: int, x: float, y: float, age: float, drive: int
    ) -> None:
        self.states += 1
        if self.first is None:
            self.first = (t, stamp_ns)
        self.last = (t, stamp_ns)
        self.xmin, self.xmax = min(self.xmin, x), max(self.xmax, x)
        self.ymin, self.ymax = min(self.ymin, y), max(self.ymax, y)
        if drive == ACTIVE:
            self.active += 1
            self.max_active_age = max(self.max_active_age, age)
            if age > self.max_age:
                self.over_age.append((step, age))
            if self.motion_start_ns is None:
                self.motion_start_ns = stamp_ns
        if drive == FAULT:
            self.fault_states += 1
            if not self.in_fault:
                self.fault_episodes.append([step, step])
            self.fault_episodes[-1][1] = step
        self.in_fault = drive == FAULT  # a lost state does not split an episode
        dist = math.hypot(x - self.goal[0], y - self.goal[1])
        self.final_dist = dist
        if self.motion_start_ns is None:
            return
        motion_t = (stamp_ns - self.motion_start_ns) * 1e-9
        if self.settled_at is None and motion_t >= self.settle_after and dist < self.settle_tol:
            self.settled_at = motion_t
        if self.settled_at is not None:
            self.max_dist_settled = max(self.max_dist_settled, dist)

    def status(
        self, stamp: float, name: str, level: int, message: str, values: dict[str, str]
    ) -> None:
        """One DiagnosticStatus; ``stamp``: its array's header stamp (the node's clock) [s]."""
        self.statuses[(name, level)] += 1
        self.stamps.setdefault(name, []).append(stamp)
        if name == SIM_STATUS:
            if level == ERROR and "steps" in values:
                self.sim_errors.append(int(values["steps"]))
            age = values.get("max_command_age_s")
            if age is not None:
                self.sim_max_window_age = max(self.sim_max_window_age, float(age))
        if level >= WARN:
            key = (name, level, _DIGITS.sub("#", message))
            n, first = self.messages.get(key, (0, message))
            self.messages[key] = (n + 1, first)

    def motion_time(self) -> float:
        """Simulated time from the first applied setpoint to the last state [s]."""
        if self.motion_start_ns is None:
            return 0.0
        return (self.last[1] - self.motion_start_ns) * 1e-9

    def pace(self) -> float:
        """Simulated time per wall time over the states seen (1.0: real time)."""
        if self.first is None or self.last[0] <= self.first[0]:
            return math.nan
        return (self.last[1] - self.first[1]) * 1e-9 / (self.last[0] - self.first[0])

    def _steps(self, seconds: float) -> int:
        return round(seconds / self.step_size)

    def violations(self, window: float) -> int:
        """ACTIVE states older than max_command_age with no sim ERROR within ``window`` s
        (of simulated time: steps) before or after."""
        w = self._steps(window)
        return sum(not any(abs(e - s) <= w for e in self.sim_errors) for s, _ in self.over_age)

    def episodes_reported(self) -> int:
        """FAULT episodes active at one of the sim's ERROR statuses (its `steps` value within
        the episode's steps, +-2 for the race between the status and the stepping thread)."""
        return sum(
            any(a - 2 <= e <= b + 2 for e in self.sim_errors) for a, b in self.fault_episodes
        )

    def longest_fault(self) -> float:
        """The longest FAULT episode [s of simulated time]."""
        return max(((b - a + 1) * self.step_size for a, b in self.fault_episodes), default=0.0)

    def longest_silence(self, name: str) -> float:
        """The longest gap between the stamps of ``name``'s statuses, or after the last one
        until ``end`` if set (the live monitor; the recorder lags at the end) [s]."""
        st = sorted(self.stamps.get(name, []))
        gaps = [b - a for a, b in itertools.pairwise(st)]
        if st and self.end is not None:
            gaps.append(self.end - st[-1])
        return max(gaps, default=math.nan)

    def in_box(self) -> bool:
        (x0, x1), (y0, y1) = BOX
        return (
            self.states > 0
            and x0 <= self.xmin <= self.xmax <= x1
            and (y0 <= self.ymin <= self.ymax <= y1)
        )


def _values(status: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def _level(status: Any) -> int:
    lv = status.level
    return lv[0] if isinstance(lv, bytes) else int(lv)


def _stamp_s(header: Any) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


class Monitor:
    """The live monitor: an rclpy node in this process, spun in a thread."""

    def __init__(self, figures: Figures) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        from cdpr_msgs.msg import PlatformState

        self.fig = figures
        self.lock = threading.Lock()
        self.last_rx: dict[str, float] = {}  # status name -> time.monotonic() of receipt
        rclpy.init()
        self._rclpy = rclpy
        self.node = rclpy.create_node("stress_monitor")
        best_effort = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=100,
            reliability=ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.VOLATILE,
        )
        reliable = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=100,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
        self.node.create_subscription(PlatformState, STATE_TOPIC, self._on_state, best_effort)
        self.node.create_subscription(DiagnosticArray, DIAG_TOPIC, self._on_diag, reliable)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, name="monitor", daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.1)

    def _on_state(self, m: Any) -> None:
        stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        p = m.pose.position
        with self.lock:
            self.fig.state(time.monotonic(), m.step, stamp, p.x, p.y, m.command_age, m.drive_state)

    def _on_diag(self, arr: Any) -> None:
        now, stamp = time.monotonic(), _stamp_s(arr.header)
        with self.lock:
            for s in arr.status:
                self.last_rx[s.name] = now
                self.fig.status(stamp, s.name, _level(s), s.message, _values(s))

    def silent_for(self, name: str) -> float:
        """Seconds since ``name``'s last status (0 before its first: a node starting up)."""
        with self.lock:
            last = self.last_rx.get(name)
        return 0.0 if last is None else time.monotonic() - last

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown()


@dataclass
class BagFigures:
    fig: Figures
    states: int = 0
    lost_states: int = 0
    setpoints: int = 0
    lost_setpoints: int = 0


def _counter_loss(values: list[int]) -> int:
    """Missing counter values between the first and the last seen (duplicates ignored)."""
    if not values:
        return 0
    return (max(values) - min(values) + 1) - len(set(values))


def analyse_bag(bag: Path, fig: Figures) -> BagFigures:
    """The same figures from the recorder's bag, and its loss (step/cycle gaps)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    from cdpr_msgs.msg import PlatformState, WinchSetpoint
    from cdpr_tools.bag import BagReader

    cycles: list[int] = []
    states = []
    reader = BagReader(bag)
    for m in reader.messages([STATE_TOPIC, SETPOINT_TOPIC, DIAG_TOPIC]):
        if m.topic == STATE_TOPIC:
            s = deserialize_message(m.data, PlatformState)
            stamp = s.header.stamp.sec * 1_000_000_000 + s.header.stamp.nanosec
            p = s.pose.position
            t = m.log_time_ns * 1e-9
            states.append((s.step, t, stamp, p.x, p.y, s.command_age, s.drive_state))
        elif m.topic == SETPOINT_TOPIC:
            cycles.append(deserialize_message(m.data, WinchSetpoint).cycle)
        else:
            arr = deserialize_message(m.data, DiagnosticArray)
            for st in arr.status:
                fig.status(_stamp_s(arr.header), st.name, _level(st), st.message, _values(st))
    reader.close()
    states.sort()  # in step order: FAULT episodes are runs of steps
    for step, *rest in states:
        fig.state(rest[0], step, *rest[1:])
    steps = [s[0] for s in states]
    return BagFigures(fig, len(steps), _counter_loss(steps), len(cycles), _counter_loss(cycles))


# ------------------------------------------------------------------ the run


def _ros_log_problems(text: str) -> Counter[str]:
    """WARN/ERROR/FATAL lines of a node log, digits as # (deduplicated)."""
    out: Counter[str] = Counter()
    for line in text.splitlines():
        m = re.search(r"\[(WARN|ERROR|FATAL)\] \[[\d.]+\] \[[^\]]*\]: (.*)", line)
        if m:
            out[f"{m.group(1)}: {_DIGITS.sub('#', m.group(2))[:150]}"] += 1
    return out


def dump_stacks(proc: NodeProcess, path: Path) -> None:
    """The threads of a node that stopped reporting: /proc (name, state, kernel wait
    channel) and, with gdb on the machine, every thread's backtrace."""
    pid = proc.proc.pid
    lines = [f"{time.time():.3f} {proc.name} pid {pid}"]
    for task in sorted(Path(f"/proc/{pid}/task").glob("*")):
        try:
            comm = (task / "comm").read_text().strip()
            state = (task / "stat").read_text().rsplit(")", 1)[1].split()[0]
            wchan = (task / "wchan").read_text().strip()
        except OSError:
            continue
        lines.append(f"  tid {task.name} {comm}: state {state}, wchan {wchan}")
    gdb = shutil.which("gdb")
    if gdb:
        cmd = [gdb, "-p", str(pid), "-batch", "-ex", "thread apply all bt"]
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
            lines.append(res.stdout + res.stderr)
        except subprocess.TimeoutExpired:
            lines.append("gdb: no answer in 120 s")
    path.write_text("\n".join(lines) + "\n")


def run(args: argparse.Namespace, out: Path) -> int:
    goal, max_age, dt = _settings()
    rng = random.Random(args.seed)
    domain = free_domain_id()
    stamp = time.strftime("%Y%m%d_%H%M%S")
    bag = out / f"stress_{stamp}.mcap"
    logs = out / f"logs_{stamp}"
    logs.mkdir(parents=True, exist_ok=True)
    print(
        f"stress: {args.seconds:g} s, {args.hogs} hogs, <= {args.echoers} echoers, seed "
        f"{args.seed}, ROS_DOMAIN_ID={domain} (localhost), logs {logs}",
        flush=True,
    )
    # This process's own participant (the monitor) on the same domain, localhost only.
    os.environ.update(ros_env(domain))
    base = ["--ros-args", "--params-file", str(PARAMS)]
    hogs: list[subprocess.Popen[bytes]] = []
    nodes: list[NodeProcess] = []
    sched: EchoScheduler | None = None
    monitor: Monitor | None = None
    live = Figures(goal, max_age, dt, args.settle_after, args.settle_tol)
    wall0 = time.monotonic()
    sim_code: int | None = None
    dumped: dict[str, float] = {}  # node -> seconds silent when its stacks were dumped
    dumpers: list[threading.Thread] = []
    stopped_at = time.time()
    try:
        for _ in range(args.hogs):
            hogs.append(
                subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)
            )
        nodes.append(NodeProcess("force_node", base, domain, logs))
        time.sleep(1.0)
        rec_args = ["-o", str(bag), "--discovery-wait", "2.5", *base]
        nodes.append(NodeProcess("recorder", rec_args, domain, logs))
        time.sleep(3.5)  # the recorder's discovery wait and parameter query (as the demo)
        monitor = Monitor(live)
        # The monitor is a third state subscriber: the sim waits for all three (else the
        # monitor may stand in for a recorder not matched yet, which misses the rescue).
        sim_args = ["-p", f"max_duration:={args.seconds}", "-p", "wait_for_subscribers:=3"]
        sim = NodeProcess("sim_node", [*base, *sim_args], domain, logs)
        nodes.insert(0, sim)
        wall0 = time.monotonic()
        while sim.running() and time.monotonic() < wall0 + 30.0:  # the echoers after the start
            with monitor.lock:
                if live.motion_start_ns is not None:
                    break
            time.sleep(0.01)
        sched = EchoScheduler(args.echoers, domain, logs, rng)
        end = wall0 + args.seconds  # the stress lasts --seconds of wall time
        next_report = wall0 + 60.0
        while sim.running() and time.monotonic() < end:
            sched.tick()
            time.sleep(0.05)
            for node in nodes:
                name = STATUS_OF.get(node.name)
                if name is None or node.name in dumped or not node.running():
                    continue
                silent = monitor.silent_for(name)
                if silent > args.silent:  # gdb pauses the node for seconds: a hung one only
                    dumped[node.name] = silent
                    print(f"  {node.name}: no /diagnostics for {silent:.1f} s: stacks", flush=True)
                    path = logs / f"{node.name}_stacks.txt"
                    dumper = threading.Thread(target=dump_stacks, args=(node, path), daemon=True)
                    dumper.start()
                    dumpers.append(dumper)
            if time.monotonic() >= next_report:
                next_report += 60.0
                with monitor.lock:
                    print(
                        f"  {time.monotonic() - wall0:5.0f} s: {live.states} states, max "
                        f"applied age {live.max_active_age * 1e3:.1f} ms, {len(live.over_age)} "
                        f"over, {live.fault_states} FAULT, dist {live.final_dist * 1e3:.2f} mm, "
                        f"echoers attached {sched.stats.attached}",
                        flush=True,
                    )
        sim_code = sim.proc.poll()
        sched.stop()
        for dumper in dumpers:
            dumper.join(130.0)
        time.sleep(0.5)  # the last messages reach the recorder and the monitor
    finally:
        if sched is not None:
            sched.stop()
        stopped_at = time.time()
        codes = {p.name: p.stop() for p in nodes}  # SIGINT: the sim first, then force, rec
        for h in hogs:
            h.kill()
            h.wait(5.0)
        if monitor is not None:
            monitor.close()
    wall = time.monotonic() - wall0
    if not bag.exists():
        print(f"no bag {bag}; see {logs}", file=sys.stderr)
        return 2
    print(f"run over after {wall:.0f} s wall; reading {bag.name} ...", flush=True)
    bf = analyse_bag(bag, Figures(goal, max_age, dt, args.settle_after, args.settle_tol))
    cols = [("monitor (live, best effort)", live), ("bag (recorder)", bf.fig)]
    print(f"\n{wall:.0f} s wall under stress, {args.hogs} hogs, <= {args.echoers} echoers")
    live.end = stopped_at
    report(args, cols)
    report_run(bf, {n.name: n.log() for n in nodes}, codes, sim_code, sched, dumped, logs)
    return verdict(args, [live, bf.fig])


def _settings() -> tuple[tuple[float, float], float, float]:
    """The goal, max_command_age and step size of the params file."""
    params = yaml.safe_load(PARAMS.read_text())
    fp = params["cdpr_force_node"]["ros__parameters"]
    sp = params["cdpr_sim_node"]["ros__parameters"]
    goal = (float(fp["goal_pose"][0]), float(fp["goal_pose"][1]))
    return goal, float(sp.get("max_command_age", 0.02)), float(sp.get("step_size", 0.001))


def verdict(args: argparse.Namespace, figs: list[Figures]) -> int:
    ok = all(f.violations(args.error_window) == 0 and f.in_box() for f in figs)
    print("result: PASS" if ok else "result: FAIL (a violation, or the platform left the box)")
    return 0 if ok else 1


def _fmt_ms(seconds: float) -> str:
    return f"{seconds * 1e3:.3f} ms" if seconds >= 0 else "none applied"


def report(args: argparse.Namespace, cols: list[tuple[str, Figures]]) -> None:
    """The table of figures, one column per source."""
    w, max_age = args.error_window, cols[0][1].max_age

    def share(f: Figures) -> str:
        return f"{f.fault_states} ({100.0 * f.fault_states / max(f.states, 1):.1f} %)"

    rows: list[tuple[str, Callable[[Figures], object]]] = [
        ("states", lambda f: f.states),
        ("motion time reached", lambda f: f"{f.motion_time():.1f} s"),
        ("sim pace (sim time / wall time)", lambda f: f"{f.pace():.3f}"),
        ("ACTIVE states", lambda f: f.active),
        ("largest applied-setpoint age", lambda f: _fmt_ms(f.max_active_age)),
        (f"ACTIVE states older than {max_age * 1e3:.0f} ms", lambda f: len(f.over_age)),
        (f"violations (no sim ERROR within {w:g} s)", lambda f: f.violations(w)),
        ("FAULT states (share of the states)", share),
        ("FAULT episodes (of them at an ERROR status)",
         lambda f: f"{len(f.fault_episodes)} ({f.episodes_reported()})"),
        ("longest FAULT episode", lambda f: f"{f.longest_fault():.3f} s"),
        ("sim: largest max_command_age_s of a 1 s window", lambda f: _fmt_ms(f.sim_max_window_age)),
        ("longest silence of the sim's /diagnostics",
         lambda f: f"{f.longest_silence(SIM_STATUS):.1f} s"),
        ("longest silence of the force node's /diagnostics",
         lambda f: f"{f.longest_silence(FORCE_STATUS):.1f} s"),
        ("settled at motion time",
         lambda f: f"{f.settled_at:.3f} s" if f.settled_at is not None else "never"),
        ("largest distance from the goal after settling",
         lambda f: f"{f.max_dist_settled * 1e3:.3f} mm"),
        ("final distance from the goal", lambda f: f"{f.final_dist * 1e3:.3f} mm"),
        ("x min / max", lambda f: f"{f.xmin:.4f} / {f.xmax:.4f} m"),
        ("y min / max", lambda f: f"{f.ymin:.4f} / {f.ymax:.4f} m"),
        ("inside the box [0,1]x[0,1]", lambda f: "yes" if f.in_box() else "NO"),
    ]  # fmt: skip
    print("| figure | " + " | ".join(label for label, _ in cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for name, cell in rows:
        print(f"| {name} | " + " | ".join(str(cell(f)) for _, f in cols) + " |")
    for label, f in cols:
        counts = ", ".join(
            f"{name.split(':')[0]} {LEVELS[lv]} {n}" for (name, lv), n in sorted(f.statuses.items())
        )
        print(f"/diagnostics statuses ({label}): {counts or 'none'}")
    f = cols[-1][1]
    print(f"WARN/ERROR status messages ({cols[-1][0]}; digits as #; count, first text):")
    for (name, lv, _norm), (n, first) in sorted(f.messages.items()):
        print(f"  {name.split(':')[0]} {LEVELS[lv]} x{n}: {first}")


def report_run(
    bf: BagFigures,
    logs: dict[str, str],
    codes: dict[str, int] | None,
    sim_code: int | None,
    sched: EchoScheduler | None,
    dumped: dict[str, float],
    log_dir: Path,
) -> None:
    """Recorder loss, the sim's final line, exit codes, echoers, the nodes' log lines."""
    print(
        f"recorder loss: {bf.lost_states} of {bf.states + bf.lost_states} states, "
        f"{bf.lost_setpoints} of {bf.setpoints + bf.lost_setpoints} setpoints (counter gaps)"
    )
    final = _SIM_FINAL.search(logs.get("sim_node", ""))
    if final:
        g = final.groupdict()
        print(
            f"sim final: {g['steps']} steps, {g['waits']} lockstep waits, {g['timeouts']} "
            f"lockstep timeouts, {g['stale']} stale setpoints, {g['older']} out of order, "
            f"{g['faults']} watchdog faults; wake-up lateness max {int(g['late_max']) / 1e3:.1f} ms"
        )
    else:
        print("sim final: no 'stopped after' line in its log")
    if codes is not None:
        print(f"exit codes: sim by itself {sim_code}; after SIGINT {codes} (-9: killed after 10 s)")
    for name, silent in dumped.items():
        print(f"{name} stopped reporting (silent {silent:.1f} s): {log_dir}/{name}_stacks.txt")
    if sched is not None:
        s = sched.stats
        kinds = ", ".join(f"{k}: {n}" for k, n in sorted(s.kinds.items()))
        print(
            f"echoers: {s.attached} attached (max {s.max_live} at once; {kinds}); detached "
            f"{s.sigkill} SIGKILL, {s.sigint} SIGINT; {s.stalls} SIGSTOP stalls, "
            f"{s.stall_s:.1f} s in all"
        )
    print("WARN/ERROR/FATAL log lines of the nodes (digits as #):")
    for name, text in logs.items():
        for line, n in sorted(_ros_log_problems(text).items()):
            print(f"  {name} x{n}: {line}")


def analyse_only(args: argparse.Namespace) -> int:
    """--analyse: the bag's figures of a kept run (and its node logs, if beside it)."""
    goal, max_age, dt = _settings()
    bag = args.analyse.resolve()
    bf = analyse_bag(bag, Figures(goal, max_age, dt, args.settle_after, args.settle_tol))
    log_dir = bag.parent / bag.stem.replace("stress_", "logs_", 1)
    logs = {p.stem: p.read_text(errors="replace") for p in sorted(log_dir.glob("*_node.log"))}
    report(args, [("bag (recorder)", bf.fig)])
    report_run(bf, logs, None, None, None, {}, log_dir)
    return verdict(args, [bf.fig])


def main() -> int:
    if len(sys.argv) == 4 and sys.argv[1] == "--echoer":
        echoer(int(sys.argv[2]), float(sys.argv[3]))
        return 0
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=600.0, help="stress duration [s] (wall)")
    ap.add_argument("--hogs", type=int, default=2, help="CPU-bound processes beside the nodes")
    ap.add_argument("--echoers", type=int, default=3, help="extra subscribers at most at once")
    ap.add_argument("--seed", type=int, default=None, help="random seed of the echo schedule")
    ap.add_argument("--settle-after", type=float, default=2.0, help="motion time [s]")
    ap.add_argument("--settle-tol", type=float, default=0.01, help="settled within [m]")
    ap.add_argument("--error-window", type=float, default=1.5, help="ERROR near a state [s]")
    ap.add_argument("--silent", type=float, default=5.0, help="no status for this long: stacks")
    ap.add_argument("--keep", type=Path, help="keep the bag and node logs in this directory")
    ap.add_argument("--analyse", type=Path, metavar="BAG", help="only analyse a kept run's bag")
    args = ap.parse_args()
    if args.analyse:
        return analyse_only(args)
    if args.seed is None:
        args.seed = random.SystemRandom().randrange(2**31)
    if args.keep:
        return run(args, args.keep.resolve())
    with tempfile.TemporaryDirectory() as tmp:
        return run(args, Path(tmp))


if __name__ == "__main__":
    sys.exit(main())
