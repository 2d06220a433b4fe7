"""Judging a device under test from the bus log: its contract, and what cannot be judged without its frames.

A ``--dut`` run is the scenario followed by a **contract check** (:func:`contract_check`): once the
scenario's time is over, the bench's side of the loop falls silent for :data:`OUTAGE_S` (a send-side
``silence`` fault of that process), then comes back for :data:`RECOVER_S`. The scenario's own
verdicts are judged on the log up to the scenario's end (:func:`truncate_log`), the contract
verdicts (:func:`contract_verdicts`) on the whole log:

* per message the DUT must send: CRC errors, repeated counters, frames lost (skipped counters),
  cycle-time violations (> 1.5 cycles), mean period against the DBC cycle;
* an ECU: its commands at their safe value after its inputs time out, and held until they return
  (``safe state after the <input> timeout``); a non-safe command again after they return
  (``recovery after <input> returns``);
* a plant: ``SafeState`` in its truth frame after the commands time out and cleared after they return
  (when it sends that frame), its sensors on time throughout.

Verdicts that need frames the DUT does not send (the tester-only frames of
:class:`canhil.dut.contract.Loop`) are moved out of the verdicts into
:class:`canhil.runner.scenario.NotJudged` entries with the reason (:func:`split_not_judged`): never passed,
never failed.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import can

from canhil.codec import Network, RxMonitor
from canhil.dut.contract import (
    RECOVERY_FRAMES,
    SAFE_STATE_SIGNAL,
    SAFE_VALUES,
    TIMEOUT_CYCLES,
    Contract,
    cycle_s,
    timeout_s,
)
from canhil.runner.scenario import Judge, NotJudged, RunConfig, Scenario, Verdict

OUTAGE_LEAD_S = 0.1
"""The contract check's outage starts this long after the scenario's end."""
OUTAGE_S = 0.15
"""How long the bench's side stays silent: many timeouts of every loop message (10 ms cycles: 30 ms)."""
RECOVER_S = 0.25
"""Time after the outage for the DUT to recover before the run ends."""
REALTIME_MARGIN_S = 0.005
"""Margin of the safe-state and recovery limits for the operating system's scheduling (both ends of
the bus are processes: a late wake-up of the DUT or of the bench's side)."""
CYCLE_VIOLATION_PCT = 5.0
"""Share of a DUT message's frames allowed later than 1.5 cycles (the bench's own real-time limit)."""
PERIOD_TOLERANCE = 0.10
"""Mean period of a DUT message within 10 % of its DBC cycle."""
FIND_SLACK_S = 0.05
"""The outage is looked for in the log within this slack around its planned window."""


@dataclass(frozen=True)
class ContractCheck:
    """The contract check of a ``--dut`` run: which bench node falls silent when (scenario time)."""

    contract: Contract
    scenario_s: float
    silent_node: str
    start_s: float
    end_s: float
    extra_s: float

    @property
    def fault(self) -> str:
        """The ``--faults`` entry of the bench's silenced process."""
        return f"silence:node={self.silent_node},start={self.start_s!r},end={self.end_s!r}"

    @property
    def duration_s(self) -> float:
        return self.scenario_s + self.extra_s


def contract_check(contract: Contract, scenario_s: float) -> ContractCheck:
    """The outage and recovery appended to a scenario of ``scenario_s`` seconds."""
    silent = "PLANT" if contract.role == "ecu" else "ECU"
    start = scenario_s + OUTAGE_LEAD_S
    return ContractCheck(contract, scenario_s, silent, start, start + OUTAGE_S, OUTAGE_LEAD_S + OUTAGE_S + RECOVER_S)


def faults_on_dut(fault_text: str, contract: Contract, network: Network) -> list[str]:
    """The faults of ``fault_text`` the bench cannot inject because they act on the DUT's own frames
    (faults are applied where a frame is sent: a ``silence`` of the DUT's node, a ``drop`` / ``delay`` /
    ``corrupt`` / ``freeze`` naming one of its messages)."""
    from canhil.faults import Silence, parse_faults

    own = {network[m].frame_id: m for m in (*contract.must_send, *contract.may_send) if m in network.messages}
    out = []
    for f in parse_faults(fault_text, network).faults:
        if isinstance(f, Silence):
            if f.node == contract.node:
                out.append(f"silence of {f.node}")
            continue
        ids = getattr(f, "ids", None)
        hit = sorted(own[i] for i in (ids or ()) if i in own)
        if hit:
            out.append(f"{type(f).__name__.lower()} of {', '.join(hit)}")
    return out


@dataclass
class _Frames:
    t: list[float]
    values: list[dict[str, float]]
    crc: int = 0
    dlc: int = 0
    repeated: int = 0
    lost: int = 0


def read_frames(log_path: Path, network: Network, names: Iterable[str]) -> tuple[dict[str, _Frames], float]:
    """Good frames (times from the log's first frame, decoded values) and E2E error counts of ``names``."""
    wanted = {network[n].frame_id: n for n in names}
    out = {n: _Frames([], []) for n in wanted.values()}
    monitors = {n: RxMonitor(network[n]) for n in wanted.values()}
    t0: float | None = None
    with can.LogReader(str(log_path)) as reader:
        for msg in reader:
            if msg.is_error_frame:
                continue
            if t0 is None:
                t0 = msg.timestamp
            name = wanted.get(msg.arbitration_id)
            if name is None or msg.is_extended_id:
                continue
            t = msg.timestamp - t0
            rx = monitors[name].receive(round(t * 1e9), bytes(msg.data))
            if rx.error is not None:
                continue
            f = out[name]
            f.lost += rx.lost
            f.t.append(t)
            f.values.append({k: float(v) for k, v in rx.values.items()})
    for name, mon in monitors.items():
        out[name].crc = mon.errors["crc"]
        out[name].dlc = mon.errors["dlc"]
        out[name].repeated = mon.errors["counter_repeated"]
    return out, 0.0 if t0 is None else t0


def truncate_log(src: Path, dst: Path, until_s: float) -> int:
    """Copy the frames of ``src`` up to ``until_s`` after its first frame into ``dst``; returns how many."""
    n = 0
    t0: float | None = None
    with can.LogReader(str(src)) as reader, can.Logger(str(dst)) as writer:
        for msg in reader:
            if t0 is None:
                t0 = msg.timestamp
            if msg.timestamp - t0 > until_s:
                break
            writer.on_message_received(msg)
            n += 1
    return n


def _gap(t: Sequence[float], lo: float, hi: float) -> tuple[float, float]:
    """The largest gap between frames of ``t`` that overlaps ``[lo, hi]``: (last before, first after)."""
    best = (math.nan, math.nan)
    width = -1.0
    for a, b in zip(t, t[1:], strict=False):
        if b < lo or a > hi:
            continue
        if b - a > width:
            width, best = b - a, (a, b)
    return best


def _is_safe(values: Mapping[str, float], message: str) -> bool:
    signal, safe, _ = SAFE_VALUES[message]
    return abs(values[signal] - safe) < 1e-9


def contract_verdicts(log_path: Path, check: ContractCheck, network: Network, frames: dict[str, _Frames] | None = None
                      ) -> tuple[list[Verdict], list[NotJudged], dict[str, float]]:
    """The DUT's contract verdicts from the whole log of a ``--dut`` run (see the module docstring);
    ``frames``: :func:`read_frames` of it, if already read."""
    c = check.contract
    if frames is None:
        frames, _ = read_frames(log_path, network, _names(c, network))
    verdicts: list[Verdict] = []
    skipped: list[NotJudged] = []
    metrics: dict[str, float] = {}
    for m in c.must_send:
        f = frames[m]
        cyc = cycle_s(network, m)
        periods = [b - a for a, b in zip(f.t, f.t[1:], strict=False)]
        late = sum(1 for p in periods if p > 1.5 * cyc)
        mean = (f.t[-1] - f.t[0]) / (len(f.t) - 1) if len(f.t) > 1 else math.nan
        metrics[f"dut_frames[{m}]"] = float(len(f.t))
        metrics[f"dut_mean_period_s[{m}]"] = mean
        verdicts += [
            Verdict(f"DUT {m}: frames with a wrong CRC", float(f.crc), "<=", 0),
            Verdict(f"DUT {m}: frames with a wrong DLC", float(f.dlc), "<=", 0),
            Verdict(f"DUT {m}: alive counter repeated", float(f.repeated), "<=", 0),
            Verdict(f"DUT {m}: frames lost (alive counter skipped)", float(f.lost), "<=", 0),
            Verdict(f"DUT {m}: cycle time, frames later than 1.5 x {cyc * 1e3:g} ms",
                    100.0 * late / max(len(periods), 1), "<=", CYCLE_VIOLATION_PCT, "%"),
            Verdict(f"DUT {m}: mean period off the DBC cycle {cyc * 1e3:g} ms (relative)",
                    abs(mean / cyc - 1.0) if mean == mean else math.nan, "<=", PERIOD_TOLERANCE),
        ]
    for m in c.may_send:
        if m in frames and not frames[m].t:
            skipped.append(NotJudged(f"DUT {m}: E2E and cycle time", f"the DUT does not send {m}"))
        elif m in frames:
            f = frames[m]
            verdicts.append(Verdict(f"DUT {m}: E2E errors (CRC, DLC, repeated counter)",
                                    float(f.crc + f.dlc + f.repeated), "<=", 0))
    lo, hi = check.start_s - FIND_SLACK_S, check.end_s + FIND_SLACK_S
    if c.role == "ecu":
        inputs = [s for s in c.loop.sensors if s in frames]
        before, after = _gap(frames[inputs[0]].t, lo, hi) if inputs else (math.nan, math.nan)
        for s in inputs[1:]:
            b, a = _gap(frames[s].t, lo, hi)
            before, after = max(before, b), min(after, a)  # every input silent: the last and the first of them
        metrics["dut_check_inputs_silent_s"] = after - before
        timeout = max(timeout_s(network, s) for s in inputs)
        recover = max(RECOVERY_FRAMES * cycle_s(network, s) for s in inputs)
        label = "/".join(inputs)
        for cmd in c.must_send:
            f = frames[cmd]
            cyc = cycle_s(network, cmd)
            safe_limit = timeout + cyc + REALTIME_MARGIN_S
            inside = [(t, v) for t, v in zip(f.t, f.values, strict=True) if before < t < after]
            unsafe = [t for t, v in inside if not _is_safe(v, cmd)]
            first_safe = next((t for t, v in inside if (not unsafe or t > unsafe[-1])), math.inf)
            signal, _, words = SAFE_VALUES[cmd]
            verdicts.append(Verdict(
                f"DUT safe state after the {label} timeout: {cmd}.{signal} = {words} from (after the last input frame, "
                f"held until it returns)", first_safe - before if before == before else math.nan, "<=", safe_limit,
                "s"))
            metrics[f"dut_safe_limit_s[{cmd}]"] = safe_limit
            if not c.loop.recovery_shows:
                skipped.append(NotJudged(f"DUT recovery after {label} returns ({cmd})",
                                         f"the {c.loop.name} loop commands the safe value {words} in normal operation "
                                         f"too: a recovery does not show in {cmd}"))
                continue
            first_back = next((t for t, v in zip(f.t, f.values, strict=True) if t >= after and not _is_safe(v, cmd)),
                              math.inf)
            rec_limit = recover + cyc + REALTIME_MARGIN_S
            verdicts.append(Verdict(f"DUT recovery after {label} returns: a non-safe {cmd} within",
                                    first_back - after if after == after else math.nan, "<=", rec_limit, "s"))
    else:
        cmds = [m for m in c.loop.commands if m in frames]
        before, after = _gap(frames[cmds[0]].t, lo, hi) if cmds else (math.nan, math.nan)
        metrics["dut_check_inputs_silent_s"] = after - before
        truth_msg, truth_sig = SAFE_STATE_SIGNAL
        if truth_msg not in c.may_send:
            skipped.append(NotJudged("DUT safe state after the command timeout",
                                     f"the {c.loop.name} loop has no safe-state signal on the bus"))
        elif not frames[truth_msg].t:
            skipped.append(NotJudged("DUT safe state after the command timeout",
                                     f"needs {truth_msg}.{truth_sig}; the DUT does not send {truth_msg}"))
        else:
            f = frames[truth_msg]
            timeout = max(timeout_s(network, m) for m in cmds)
            tcyc = cycle_s(network, truth_msg)
            first = next((t for t, v in zip(f.t, f.values, strict=True) if t > before and v[truth_sig] >= 0.5),
                         math.inf)
            verdicts.append(Verdict(f"DUT safe state after the command timeout: {truth_msg}.{truth_sig} = 1 within",
                                    first - before, "<=", timeout + tcyc + REALTIME_MARGIN_S, "s"))
            back = next((t for t, v in zip(f.t, f.values, strict=True) if t > after and v[truth_sig] < 0.5), math.inf)
            recover = max(RECOVERY_FRAMES * cycle_s(network, m) for m in cmds)
            verdicts.append(Verdict(f"DUT recovery after the commands return: {truth_msg}.{truth_sig} = 0 within",
                                    back - after, "<=", recover + tcyc + REALTIME_MARGIN_S, "s"))
        for s in c.must_send:
            seen = [t for t in frames[s].t if before < t < after]
            cyc = cycle_s(network, s)
            expected = (after - before) / cyc - 1 if after == after else math.nan
            verdicts.append(Verdict(f"DUT {s} keeps coming while the commands are lost (share of its cycles)",
                                    len(seen) / expected if expected and expected > 0 else math.nan, ">=", 0.9))
    return verdicts, skipped, metrics


NEEDS: dict[str, tuple[str, ...]] = {}
"""Verdict name (or its start, ending in ``*``) -> the messages it is computed from that a DUT may not
send. Scenario packages register theirs (:func:`register_needs`; canhil's: ``hil_tests/dut_needs.py``)."""


def register_needs(needs: Mapping[str, Sequence[str]]) -> None:
    """Declare which optional messages verdicts need (by name; a trailing ``*`` matches a prefix)."""
    for name, messages in needs.items():
        NEEDS[name] = tuple(messages)


def needs_of(name: str) -> tuple[str, ...]:
    """The optional messages verdict ``name`` is computed from (:data:`NEEDS`)."""
    if name in NEEDS:
        return NEEDS[name]
    for key, messages in NEEDS.items():
        if key.endswith("*") and name.startswith(key[:-1]):
            return messages
    return ()


def _names(contract: Contract, network: Network) -> set[str]:
    return {*contract.must_send, *contract.may_send, *contract.receives} & set(network.messages)


def absent_messages(log_path: Path, network: Network, contract: Contract,
                    frames: dict[str, _Frames] | None = None) -> set[str]:
    """The optional messages of the DUT that are not in the log (``frames``: :func:`read_frames` of it)."""
    if frames is None:
        frames, _ = read_frames(log_path, network, _names(contract, network))
    return {m for m in contract.may_send if m in frames and not frames[m].t and frames[m].crc == 0
            and frames[m].dlc == 0}


def split_not_judged(verdicts: Sequence[Verdict], absent: set[str]) -> tuple[list[Verdict], list[NotJudged]]:
    """Verdicts that need none of the ``absent`` messages, and the others as :class:`NotJudged`."""
    kept: list[Verdict] = []
    skipped: list[NotJudged] = []
    for v in verdicts:
        missing = [m for m in needs_of(v.name) if m in absent]
        if missing:
            skipped.append(NotJudged(v.name, f"needs {', '.join(missing)}, which the DUT does not send"))
        else:
            kept.append(v)
    return kept, skipped


def judge_dut(scenario: Scenario, config: RunConfig, check: ContractCheck, full_log: Path, log_path: Path,
              judge: Judge | None = None) -> tuple[list[Verdict], list[NotJudged], dict[str, float]]:
    """Judge a ``--dut`` run: the scenario on its part of the log (written to ``log_path``), then the
    contract on the whole ``full_log``; what needs frames the DUT does not send is not judged."""
    truncate_log(full_log, log_path, check.scenario_s)
    config.dut = check.contract.role
    network = config.net()
    frames, _ = read_frames(full_log, network, _names(check.contract, network))
    absent = absent_messages(full_log, network, check.contract, frames)
    not_judged: list[NotJudged] = []
    try:
        verdicts, metrics = (judge or scenario.judge)(log_path, scenario.config_for(config))
    except (KeyError, ValueError, IndexError) as exc:
        if not absent:
            raise
        # the judge cannot run without the frames the DUT leaves out (a plant without its truth frame)
        verdicts, metrics = [], {}
        not_judged.append(NotJudged(f"{scenario.name}: the scenario's verdicts",
                                    f"its judge needs {', '.join(sorted(absent))}, which the DUT does not send "
                                    f"({type(exc).__name__}: {exc})"))
    verdicts, skipped = split_not_judged(verdicts, absent)
    not_judged += skipped
    more, skipped, dut_metrics = contract_verdicts(full_log, check, network, frames)
    metrics.update(dut_metrics)
    return [*verdicts, *more], [*not_judged, *skipped], metrics


__all__ = ["OUTAGE_S", "RECOVER_S", "TIMEOUT_CYCLES", "ContractCheck", "absent_messages", "contract_check",
           "contract_verdicts", "faults_on_dut", "judge_dut", "needs_of", "register_needs", "split_not_judged",
           "truncate_log"]
