"""Mutation tests of the bench: broken ECUs and plants that the fault scenarios must catch.

A bench is only trusted if a defective ECU cannot pass it. Each :class:`Mutant`
is one defect, built without touching production code: the ECU and plant
classes are compiled (mypyc), so a mutant either sets the documented
attributes of the built node (the receive monitors' timeout and recovery
count, a held command's safe value) or wraps the node in a :class:`Wrapped`
node that rewrites the frames it sends or receives (a stuck alive counter, a
CRC the ECU no longer checks, a wrong safe output) or reacts after each of its
tasks (no recovery after a fault).

:data:`MUTANTS` lists them with the scenarios that must catch each one and
the verdict that must fail there (:attr:`Mutant.catches`);
:func:`run_mutant` runs a scenario with a mutant in virtual time and
:func:`mutation_table` renders the table of ``docs/hil.md`` ("Faults and
mutants"), which ``tests/test_mutants.py`` checks: every mutant caught by the
named verdict, and the unmutated ECU passing the same runs.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from canhil.codec import MessageCodec, Network
from canhil.node import Frame, Node, Port, Task
from canhil.runner.scenario import RunConfig, RunResult, Scenario, Verdict, load_scenarios

ECU = "ECU"
PLANT = "PLANT"
FALLBACK = "FALLBACK"
NEVER = 1 << 30
"""A recovery count no monitor ever reaches."""


# -- frame surgery --------------------------------------------------------------------

def reseal(codec: MessageCodec, data: bytearray) -> bytes:
    """``data`` with its E2E CRC recomputed (a protected message)."""
    data[codec.crc_index] = codec._crc_of(bytes(data))
    return bytes(data)


def with_counter(codec: MessageCodec, data: bytes, counter: int) -> bytes:
    """``data`` with alive counter ``counter`` and a CRC that fits."""
    out = bytearray(data)
    i, bit = codec.counter_byte, codec.counter_bit
    out[i] = (out[i] & ~(15 << bit) & 0xFF) | ((counter & 15) << bit)
    return reseal(codec, out)


# -- the wrapping node ----------------------------------------------------------------

FrameFilter = Callable[[Node, int, Frame], Frame | None]
"""``filter(inner, t_ns, frame)``: the frame to pass on (``None``: none)."""


class _FilterPort:
    def __init__(self, wrapper: Wrapped, port: Port) -> None:
        self.wrapper = wrapper
        self.port = port

    def send(self, frame: Frame) -> None:
        w = self.wrapper
        out = w.outgoing(w.inner, w.inner.now_ns, frame) if w.outgoing is not None else frame
        if out is not None:
            self.port.send(out)


class Wrapped(Node):
    """A node that runs ``inner`` unchanged and filters what it sends and receives.

    Parameters
    ----------
    inner
        The node (an ECU or plant node, compiled or not).
    outgoing, incoming
        Frame filters on the way out and in (``None``: pass).
    after_task
        ``after_task(inner, t_ns)``: called after each of ``inner``'s task activations.
    """

    def __init__(self, inner: Node, *, outgoing: FrameFilter | None = None, incoming: FrameFilter | None = None,
                 after_task: Callable[[Node, int], None] | None = None) -> None:
        super().__init__(inner.network, inner.name)
        self.inner = inner
        self.outgoing = outgoing
        self.incoming = incoming
        self.after_task = after_task
        self.tasks = [Task(t.name, t.period_ns, t.phase_ns, self._wrap(t.run)) for t in inner.tasks]

    def _wrap(self, run: Callable[[int], None]) -> Callable[[int], None]:
        def task(t_ns: int) -> None:
            self.inner.now_ns = t_ns
            run(t_ns)
            if self.after_task is not None:
                self.after_task(self.inner, t_ns)
        return task

    def attach(self, port: Port) -> None:
        self._port = port
        self.inner.attach(_FilterPort(self, port))

    def start(self, t_ns: int) -> None:
        self.inner.start(t_ns)

    def stop(self, t_ns: int) -> None:
        self.inner.stop(t_ns)

    def wants(self, arbitration_id: int, is_extended: bool = False) -> bool:
        return self.inner.wants(arbitration_id, is_extended)

    def deliver(self, t_ns: int, frame: Frame) -> None:
        out = self.incoming(self.inner, t_ns, frame) if self.incoming is not None else frame
        if out is not None:
            self.inner.deliver(t_ns, out)


# -- the defects ---------------------------------------------------------------------

def _codec(net: Network, frame: Frame) -> MessageCodec | None:
    return net.lookup(frame.arbitration_id, frame.is_extended)


def _monitors(node: Any) -> list[Any]:
    return list(node.inputs.values())


def no_fallback(node: Node) -> Node:
    """The ECU keeps driving on invalid input: its monitors never time out and need no good frames to
    be valid again (a bad frame is still rejected: the ECU drives on the last good values)."""
    for m in _monitors(node):
        m.timeout_ns = None
        m.recovery_frames = 0
    return node


def timeout_cycles(cycles: int) -> Callable[[Node], Node]:
    """The receive timeout is ``cycles`` cycle times instead of 3."""
    def apply(node: Node) -> Node:
        for m in _monitors(node):
            if m.codec.cycle_time_ns:
                m.timeout_ns = cycles * m.codec.cycle_time_ns
        return node
    return apply


def no_ecu_recovery(node: Node) -> Node:
    """After its first fallback the ECU never trusts its inputs again (stays in FALLBACK)."""
    def after(inner: Any, t_ns: int) -> None:
        if inner.mode == FALLBACK:
            for m in _monitors(inner):
                m.recovery_frames = NEVER
    return Wrapped(node, after_task=after)


def crc_unchecked(node: Node) -> Node:
    """The ECU does not check the E2E CRC: every received frame arrives with a CRC that fits its bytes."""
    net = node.network

    def incoming(inner: Node, t_ns: int, frame: Frame) -> Frame | None:
        codec = _codec(net, frame)
        if codec is None or not codec.protected or frame.is_error or len(frame.data) != codec.length:
            return frame
        return Frame(frame.arbitration_id, reseal(codec, bytearray(frame.data)), frame.is_extended,
                     frame.is_remote, False, frame.sender)
    return Wrapped(node, incoming=incoming)


def counter_unchecked(node: Node) -> Node:
    """The ECU does not check the alive counter: every received frame arrives with the next counter."""
    net = node.network
    expected: dict[int, int] = {}

    def incoming(inner: Node, t_ns: int, frame: Frame) -> Frame | None:
        codec = _codec(net, frame)
        if codec is None or not codec.protected or frame.is_error or len(frame.data) != codec.length:
            return frame
        if codec.check(frame.data) is not None:
            return frame  # the CRC is still checked
        k = expected.get(frame.arbitration_id, (frame.data[codec.counter_byte] >> codec.counter_bit) & 15)
        expected[frame.arbitration_id] = (k + 1) & 15
        return Frame(frame.arbitration_id, with_counter(codec, frame.data, k), frame.is_extended,
                     frame.is_remote, False, frame.sender)
    return Wrapped(node, incoming=incoming)


def stuck_tx_counter(node: Node) -> Node:
    """The node's transmit alive counter is stuck at 0 (CRC computed over it: only the counter is wrong)."""
    net = node.network

    def outgoing(inner: Node, t_ns: int, frame: Frame) -> Frame | None:
        codec = _codec(net, frame)
        if codec is None or not codec.protected:
            return frame
        return Frame(frame.arbitration_id, with_counter(codec, frame.data, 0), frame.is_extended,
                     frame.is_remote, False, frame.sender)
    return Wrapped(node, outgoing=outgoing)


def wrong_safe_output(message: str, values: Mapping[str, float | str]) -> Callable[[Node], Node]:
    """In FALLBACK the ECU sends ``values`` in ``message`` instead of its safe command."""
    def apply(node: Node) -> Node:
        net = node.network
        codec = net[message]

        def outgoing(inner: Any, t_ns: int, frame: Frame) -> Frame | None:
            if frame.arbitration_id != codec.frame_id or inner.mode != FALLBACK:
                return frame
            counter = (frame.data[codec.counter_byte] >> codec.counter_bit) & 15 if codec.protected else 0
            return Frame(codec.frame_id, codec.encode(values, counter), codec.is_extended, False, False,
                         frame.sender)
        return Wrapped(node, outgoing=outgoing)
    return apply


def plant_no_safe_state(node: Node) -> Node:
    """The plant never times out its command: it holds the last one for ever."""
    for c in node.commands:  # type: ignore[attr-defined]
        c.monitor.timeout_ns = None
    return node


def plant_safe_value(value: Any) -> Callable[[Node], Node]:
    """The plant's safe command is ``value`` (e.g. 2 V, HOLD) instead of 0 V / VENT."""
    def apply(node: Node) -> Node:
        for c in node.commands:  # type: ignore[attr-defined]
            c.safe_value = value
        return node
    return apply


def plant_no_recovery(node: Node) -> Node:
    """Once its command has timed out, the plant never accepts a command again."""
    seen_valid: list[bool] = [False]

    def after(inner: Any, t_ns: int) -> None:
        valid = all(c.valid for c in inner.commands)
        if valid:
            seen_valid[0] = True
        elif seen_valid[0]:
            for c in inner.commands:
                c.monitor.recovery_frames = NEVER
    return Wrapped(node, after_task=after)


def chattering_command(amplitude_v: float) -> Callable[[Node], Node]:
    """The ECU's motor voltage alternates by +-``amplitude_v`` every frame (its boundary layer removed:
    the bang-bang part of the law reaches the bridge)."""
    def apply(node: Node) -> Node:
        net = node.network
        codec = net["ETC_Cmd"]
        sign = [1.0]

        def outgoing(inner: Any, t_ns: int, frame: Frame) -> Frame | None:
            if frame.arbitration_id != codec.frame_id or frame.is_error:
                return frame
            values = codec.decode(frame.data)
            sign[0] = -sign[0]
            u = max(-12.0, min(12.0, float(values["MotorVoltage"]) + sign[0] * amplitude_v))
            counter = (frame.data[codec.counter_byte] >> codec.counter_bit) & 15
            return Frame(codec.frame_id, codec.encode({**values, "MotorVoltage": u}, counter), codec.is_extended,
                         False, False, frame.sender)
        return Wrapped(node, outgoing=outgoing)
    return apply


def diagnostics_starve_the_loop(hold_ns: int) -> Callable[[Node], Node]:
    """The ECU answers each diagnostic request inside its control task: no ``ETC_Cmd`` for ``hold_ns``
    after a request arrives (the loop is starved while the service runs)."""
    def apply(node: Node) -> Node:
        net = node.network
        cmd = net["ETC_Cmd"].frame_id
        requests = {net[n].frame_id for n in ("Diag_Request", "Diag_Functional")}
        busy_until = [-1]

        def incoming(inner: Any, t_ns: int, frame: Frame) -> Frame | None:
            if frame.arbitration_id in requests:
                busy_until[0] = t_ns + hold_ns
            return frame

        def outgoing(inner: Any, t_ns: int, frame: Frame) -> Frame | None:
            return None if frame.arbitration_id == cmd and t_ns < busy_until[0] else frame
        return Wrapped(node, incoming=incoming, outgoing=outgoing)
    return apply


# -- the table ------------------------------------------------------------------------

@dataclass(frozen=True)
class Mutant:
    """One defect of the ECU or of the plant, and where it must be caught.

    ``catches`` maps each scenario that must catch the mutant to the names of the verdicts that
    must fail there (each of them).
    """

    name: str
    target: str
    description: str
    mutate: Callable[[Node], Node]
    catches: Mapping[str, tuple[str, ...]]
    controller: str | None = None

    def apply(self, nodes: Sequence[Node]) -> list[Node]:
        """``nodes`` with the one named :attr:`target` mutated."""
        hits = [k for k, n in enumerate(nodes) if n.name == self.target]
        if len(hits) != 1:
            raise ValueError(f"mutant {self.name}: {len(hits)} nodes named {self.target}")
        out = list(nodes)
        out[hits[0]] = self.mutate(out[hits[0]])
        return out


UNPOWERED = "plate settled at its unpowered angle +-0.5 deg (model: limp-home or where it sticks)"

MUTANTS: tuple[Mutant, ...] = (
    Mutant("no fallback", ECU, "ECU keeps driving on invalid input (no timeout, no invalidation)", no_fallback, {
        "etc_sensor_fault": ("burst: ECU 0 V after the first bad frame", "burst: FALLBACK + FaultCrc reported",
                             "drop: ECU 0 V after the last sensor frame"),
        "bus_stress": ("babble window: ECU FALLBACK + FaultTimeout reported",),
        "etc_busoff_plant": ("ECU 0 V after the last sensor frame",),
        "etc_error_passive": ("plant errors: ECU 0 V after the last sensor frame",),
        "pta_sensor_fault": ("ECU VENT after the first bad frame", "FALLBACK + FaultCrc reported"),
    }),
    Mutant("6-cycle timeout", ECU, "ECU's receive timeout is 6 cycle times instead of 3", timeout_cycles(6), {
        "etc_sensor_fault": ("drop: ECU 0 V after the last sensor frame",),
        "etc_busoff_plant": ("ECU 0 V after the last sensor frame",),
        "etc_error_passive": ("plant errors: ECU 0 V after the last sensor frame",),
    }),
    Mutant("no recovery", ECU, "ECU stays in FALLBACK after its first fault", no_ecu_recovery, {
        "etc_sensor_fault": ("burst: recovery, settled at the setpoint", "FALLBACK reported outside the fault windows"),
        "bus_stress": ("after the babble: ECU CLOSED_LOOP again",),
        "etc_busoff_plant": ("recovery: settled at the setpoint",),
    }),
    Mutant("CRC not checked", ECU, "ECU accepts frames whose E2E CRC is wrong", crc_unchecked, {
        "etc_sensor_fault": ("burst: FALLBACK + FaultCrc reported",),
    }),
    Mutant("counter not checked", ECU, "ECU accepts repeated (stale) alive counters", counter_unchecked, {
        "etc_sensor_fault": ("frozen: ECU 0 V after the first stale frame", "frozen: FALLBACK + FaultCounter reported"),
    }),
    Mutant("stuck counter", ECU, "ECU's transmit alive counter stuck at 0", stuck_tx_counter, {
        "etc_sensor_fault": ("counter/CRC errors (unfaulted messages)",),
        "etc_cmd_timeout": ("plant SafeState cleared after resuming",),
        "pta_timeout": ("plant SafeState cleared after resuming",),
        "bus_timing": ("counter/CRC/DLC errors",),
        "etc_error_frames": ("plant SafeState frames during the errors",),
    }),
    Mutant("ECU safe output +2 V", ECU, "in FALLBACK the ECU sends +2 V instead of 0 V",
           wrong_safe_output("ETC_Cmd", {"MotorVoltage": 2.0}), {
               "etc_sensor_fault": ("burst: ECU 0 V after the first bad frame",
                                    "drop: ECU 0 V after the last sensor frame"),
               "etc_busoff_plant": ("ECU 0 V after the last sensor frame",),
           }),
    Mutant("ECU safe output HOLD", ECU, "in FALLBACK the pneumatic ECU sends HOLD instead of VENT",
           wrong_safe_output("PTA_ValveCmd", {"Valve": "HOLD"}), {
               "pta_sensor_fault": ("ECU VENT after the first bad frame", "throttle closed (1 deg from the stop)"),
           }),
    Mutant("chattering command", ECU, "ECU's motor voltage alternates by +-1.5 V every 1 ms frame (no boundary layer)",
           chattering_command(1.5), {
               "etc_step": ("voltage total variation at the held angle (worst hold)",),
           }),
    Mutant("diagnostics starve the loop", ECU, "ECU sends no ETC_Cmd for 3 ms after each diagnostic request",
           diagnostics_starve_the_loop(3_000_000), {
               "diag_dtc_sensor_fault": ("ETC_Cmd period deviation (worst, outside the fault)",),
               "diag_session_timeout": ("ETC_Cmd period deviation (worst, outside the fault)",),
           }),
    Mutant("plant no safe state", PLANT, "plant holds the last command when it times out", plant_no_safe_state, {
        "etc_cmd_timeout": ("plant SafeState after the last command",),
        "pta_timeout": ("plant SafeState after the last command",),
        "bus_stress": ("babble window: plant SafeState frames",),
        "etc_busoff_ecu": ("plant SafeState after the last command",),
        "etc_frame_delay": ("plant SafeState after the last command in time",),
    }),
    Mutant("plant safe output +2 V", PLANT, "plant's safe command is +2 V instead of 0 V", plant_safe_value(2.0), {
        "etc_cmd_timeout": (UNPOWERED,),
    }),
    Mutant("plant safe output HOLD", PLANT, "pneumatic plant holds (HOLD) instead of VENT when it times out",
           plant_safe_value(0), {
               "pta_timeout": ("throttle closed (1 deg from the stop)",),
           }),
    Mutant("plant counter not checked", PLANT, "plant accepts any alive counter (stale or reordered commands too)",
           counter_unchecked, {
               "etc_frame_delay": ("plant out of SafeState while late and in-time commands interleave (frames)",),
           }),
    Mutant("plant no recovery", PLANT, "plant stays in its safe state after the first timeout", plant_no_recovery, {
        "etc_cmd_timeout": ("plant SafeState cleared after resuming",),
        "pta_timeout": ("plant SafeState cleared after resuming",),
        "etc_busoff_ecu": ("plant SafeState cleared after the ECU rejoins",),
        "etc_frame_delay": ("plant SafeState cleared after the interleaving ends",),
    }),
)
"""Every mutant with the scenarios and verdicts that must catch it."""


def mutant(name: str) -> Mutant:
    for m in MUTANTS:
        if m.name == name:
            return m
    raise KeyError(f"no mutant {name!r}; one of {', '.join(m.name for m in MUTANTS)}")


def run_mutant(scenario: Scenario, m: Mutant | None, out_dir: Path, config: RunConfig | None = None) -> RunResult:
    """Run ``scenario`` once (its controller under test, its default vehicle) with mutant ``m`` (``None``:
    the unmutated nodes), virtual time."""
    cfg = config or RunConfig()
    cfg = replace(cfg, controller=cfg.controller or scenario.controllers[0])
    if m is None:
        return scenario.run(cfg, out_dir)
    build = scenario.build
    mutated = replace(scenario, build=lambda c: m.apply(build(c)))
    return mutated.run(cfg, out_dir)


@dataclass(frozen=True)
class Catch:
    """One mutant × scenario: the verdicts that had to fail, as measured."""

    mutant: str
    scenario: str
    expected: tuple[Verdict, ...]
    missing: tuple[str, ...]
    """Expected verdict names the run did not produce (a table error)."""
    failed_total: int

    @property
    def caught(self) -> bool:
        return not self.missing and all(not v.passed for v in self.expected)


def catches(mutants: Sequence[Mutant] = MUTANTS, scenarios: Mapping[str, Scenario] | None = None,
            out_dir: Path | None = None) -> list[Catch]:
    """Run every mutant × scenario of the table."""
    registry = scenarios if scenarios is not None else load_scenarios()
    out: list[Catch] = []
    with tempfile.TemporaryDirectory() as tmp:
        base = out_dir or Path(tmp)
        for m in mutants:
            for name, expected in m.catches.items():
                result = run_mutant(registry[name], m, base / f"{_slug(m.name)}-{name}")
                by_name = {v.name: v for v in result.verdicts}
                out.append(Catch(m.name, name, tuple(by_name[e] for e in expected if e in by_name),
                                 tuple(e for e in expected if e not in by_name),
                                 sum(1 for v in result.verdicts if not v.passed)))
    return out


_CACHE: dict[str, Any] = {}


def cached_catches() -> list[Catch]:
    """:func:`catches` of the whole table, run once per process (the test and the docs share it)."""
    if "catches" not in _CACHE:
        _CACHE["catches"] = catches()
    return list(_CACHE["catches"])


def table_scenarios() -> list[str]:
    """Every scenario of the table, in first-use order."""
    out: list[str] = []
    for m in MUTANTS:
        out += [n for n in m.catches if n not in out]
    return out


def cached_clean() -> dict[str, RunResult]:
    """The unmutated runs of :func:`table_scenarios` (their controller under test, default vehicle), once."""
    if "clean" not in _CACHE:
        registry = load_scenarios()
        with tempfile.TemporaryDirectory() as tmp:
            _CACHE["clean"] = {n: run_mutant(registry[n], None, Path(tmp) / n) for n in table_scenarios()}
    return dict(_CACHE["clean"])


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in text)


def _fmt(v: Verdict) -> str:
    unit = f" {v.unit}" if v.unit else ""
    measured = "inf" if math.isinf(v.measured) else ("nan" if v.measured != v.measured else f"{v.measured:.4g}")
    return f"{measured}{unit} (limit {v.comparison} {v.limit:.4g})"


def mutation_table(results: Sequence[Catch]) -> str:
    """The Markdown table: mutant × scenario × catching verdict × measured / limit."""
    rows = ["| mutant | defect | scenario | catching verdict | measured (limit) | caught |",
            "|---|---|---|---|---|---|"]
    described = {m.name: m for m in MUTANTS}
    shown = ""
    for c in results:
        m = described[c.mutant]
        for v in c.expected:
            first = c.mutant != shown
            shown = c.mutant
            rows.append(f"| {c.mutant if first else ''} | {m.description if first else ''} | "
                        f"`{c.scenario}` | {v.name} | {_fmt(v)} | {'yes' if not v.passed else '**no**'} |")
        for name in c.missing:
            rows.append(f"| {c.mutant} | {m.description} | `{c.scenario}` | {name} | (not judged) | **no** |")
    caught = sum(1 for m in MUTANTS if all(c.caught for c in results if c.mutant == m.name))
    runs = len(results)
    rows.append("")
    rows.append(f"{caught} of {len(MUTANTS)} mutants caught, in {runs} mutant runs "
                f"({sum(1 for c in results if c.caught)} caught by every named verdict).")
    return "\n".join(rows) + "\n"


FAULT_SCENARIOS: tuple[str, ...] = (
    "etc_cmd_timeout", "etc_sensor_fault", "pta_timeout", "bus_stress", "etc_frame_delay", "etc_error_frames",
    "etc_error_passive", "etc_busoff_ecu", "etc_busoff_plant", "pta_sensor_fault",
)
"""The scenarios that inject a fault into a closed loop (``bus_timing`` checks the bench without one)."""


def _num(x: float, unit: str = "", scale: float = 1.0) -> str:
    if x != x:
        return "n/a"
    if math.isinf(x):
        return "inf"
    return f"{x * scale:.3g}{unit}"


def _key_numbers(name: str, r: RunResult) -> str:
    """The figures that say what each fault did (from the verdicts and metrics of its run)."""
    m = r.metrics
    if name in ("etc_busoff_ecu", "etc_busoff_plant"):
        n = int(m.get("busoffs", 0))
        rec = [m[f"busoff[{k}]_recovery_s"] for k in range(n) if f"busoff[{k}]_recovery_s" in m]
        return (f"{n} bus-offs; recovery {', '.join(_num(x, ' ms', 1e3) for x in rec)} by the 128 x 11-bit rule "
                f"with the traffic seen (idle bus: 2.816 ms)")
    picks = {
        "etc_cmd_timeout": ("plant SafeState after the last command", UNPOWERED),
        "etc_sensor_fault": ("burst: ECU 0 V after the first bad frame", "frozen: ECU 0 V after the first stale frame"),
        "pta_timeout": ("plant SafeState after the last command", "throttle closed (1 deg from the stop)"),
        "pta_sensor_fault": ("ECU VENT after the first bad frame", "throttle closed (1 deg from the stop)"),
        "bus_stress": ("babble window: plant SafeState frames", "after the babble: ECU CLOSED_LOOP again"),
        "etc_frame_delay": ("ETC_Cmd gap: the delay beyond the deadline",
                            "plant SafeState after the last command in time"),
        "etc_error_frames": ("error frames on the bus", "highest TEC (ECU, plant): error-active throughout"),
        "etc_error_passive": ("ECU controller error-passive: highest TEC",
                              "plant controller error-passive: highest TEC"),
    }[name]
    by = {v.name: v for v in r.verdicts}
    return "; ".join(f"{p} {_num(by[p].measured, ' ' + by[p].unit if by[p].unit else '')}" for p in picks if p in by)


def faults_table(results: Mapping[str, RunResult]) -> str:
    """Fault scenarios on their default vehicle: passed verdicts and what the fault did."""
    registry = load_scenarios()
    rows = ["| scenario | fault | verdicts passed | what happened |", "|---|---|---|---|"]
    survived = 0
    for name in FAULT_SCENARIOS:
        r = results[name]
        survived += r.passed
        ok = sum(v.passed for v in r.verdicts)
        rows.append(f"| `{name}` | {registry[name].faults.replace('|', ' or ')} | {ok}/{len(r.verdicts)} | "
                    f"{_key_numbers(name, r)} |")
    rows.append("")
    rows.append(f"{survived} of {len(FAULT_SCENARIOS)} fault scenarios survived (every verdict passed) on their "
                "default vehicle, virtual time, seed 0.")
    return "\n".join(rows) + "\n"


def render_faults_section() -> str:
    """The generated part of ``docs/hil.md``'s "Faults and mutants": the faults survived and the mutants caught."""
    clean = cached_clean()
    registry = load_scenarios()
    with tempfile.TemporaryDirectory() as tmp:
        for name in FAULT_SCENARIOS:
            if name not in clean:
                clean[name] = run_mutant(registry[name], None, Path(tmp) / name)
    return ("Faults survived (the controller under test of each scenario):\n\n" + faults_table(clean)
            + "\nMutants caught (each by the named verdict, on the scenario's default vehicle):\n\n"
            + mutation_table(cached_catches()))
