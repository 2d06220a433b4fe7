"""Diagnostics in a log: ISO-TP reassembly (passive) and UDS service names.

:func:`uds_messages` follows the ISO-TP frames of the diagnostic identifiers
(0x7DF, 0x7E0 requests, 0x7E8 responses) through a log, reassembles single,
first and consecutive frames into messages (flow control frames are counted, a
wrong sequence number or a new first frame abandons a message) and names the
UDS service of each: ``describe`` says request / positive / negative response,
the sub-function and, for a negative response, the NRC in words. Used by
``canhil decode`` (a listing) and ``canhil stats`` (counts).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from canhil.isotp import frames as f
from canhil.isotp.endpoint import FUNCTIONAL_REQUEST_ID, PHYSICAL_REQUEST_ID, PHYSICAL_RESPONSE_ID
from ecu.diagnostics import services as s
from ecu.diagnostics.dtc import dtc_text, status_words

REQUEST_IDS = {PHYSICAL_REQUEST_ID: "physical", FUNCTIONAL_REQUEST_ID: "functional"}
DIAG_IDS = (FUNCTIONAL_REQUEST_ID, PHYSICAL_REQUEST_ID, PHYSICAL_RESPONSE_ID)
SUBFUNCTIONS = {
    s.DIAGNOSTIC_SESSION_CONTROL: s.SESSIONS,
    s.ECU_RESET: {1: "hardReset", 2: "keyOffOnReset", 3: "softReset"},
    s.READ_DTC_INFORMATION: {1: "reportNumberOfDTCByStatusMask", 2: "reportDTCByStatusMask",
                             4: "reportDTCSnapshotRecordByDTCNumber", 6: "reportDTCExtDataRecordByDTCNumber",
                             0x0A: "reportSupportedDTC"},
    s.SECURITY_ACCESS: {1: "requestSeed", 2: "sendKey"},
    s.ROUTINE_CONTROL: {1: "startRoutine", 2: "stopRoutine", 3: "requestRoutineResults"},
    s.TESTER_PRESENT: {0: "zeroSubFunction"},
}
WITH_SUBFUNCTION = set(SUBFUNCTIONS)


@dataclass
class UdsMessage:
    """One reassembled diagnostic message."""

    t: float
    """Time of its last frame (s, the log's clock)."""
    arbitration_id: int
    payload: bytes
    frames: int
    t_first: float

    @property
    def is_request(self) -> bool:
        return self.arbitration_id in REQUEST_IDS

    @property
    def functional(self) -> bool:
        return self.arbitration_id == FUNCTIONAL_REQUEST_ID

    @property
    def service(self) -> int:
        """The service id a request asks for or a response answers."""
        p = self.payload
        if self.is_request:
            return p[0]
        if p[0] == s.NEGATIVE_RESPONSE:
            return p[1] if len(p) > 1 else 0
        return p[0] - s.POSITIVE_OFFSET

    @property
    def kind(self) -> str:
        if self.is_request:
            return "request"
        return "negative" if self.payload[0] == s.NEGATIVE_RESPONSE else "positive"

    @property
    def nrc(self) -> int | None:
        p = self.payload
        return p[2] if self.kind == "negative" and len(p) > 2 else None

    def describe(self) -> str:
        return describe(self.payload, self.is_request, self.functional)


@dataclass
class Reassembly:
    """Messages of a log and what the reassembly met on the way."""

    messages: list[UdsMessage] = field(default_factory=list)
    flow_control: int = 0
    frames: int = 0
    problems: dict[str, int] = field(default_factory=dict)

    def problem(self, name: str) -> None:
        self.problems[name] = self.problems.get(name, 0) + 1


def uds_messages(frames: Iterable[tuple[float, int, bytes]]) -> Reassembly:
    """Reassemble ``(t, arbitration_id, data)`` frames of the diagnostic ids (others are skipped)."""
    out = Reassembly()
    partial: dict[int, tuple[float, int, bytearray, int, int]] = {}  # id -> (t0, total, buf, next sn, frames)
    for t, ident, data in frames:
        if ident not in DIAG_IDS:
            continue
        out.frames += 1
        pdu = f.parse(bytes(data))
        if pdu.error is not None:
            out.problem("invalid frame")
            continue
        if pdu.kind == f.FLOW_CONTROL:
            out.flow_control += 1
            continue
        if pdu.kind == f.SINGLE:
            if ident in partial:
                out.problem("message interrupted")
                del partial[ident]
            out.messages.append(UdsMessage(t, ident, pdu.data, 1, t))
        elif pdu.kind == f.FIRST:
            if ident in partial:
                out.problem("message interrupted")
            partial[ident] = (t, pdu.length, bytearray(pdu.data), 1, 1)
        else:
            state = partial.get(ident)
            if state is None:
                out.problem("consecutive frame without a first frame")
                continue
            t0, total, buf, sn, n = state
            if pdu.sn != sn:
                out.problem("wrong sequence number")
                del partial[ident]
                continue
            buf += pdu.data[: total - len(buf)]
            if len(buf) >= total:
                out.messages.append(UdsMessage(t, ident, bytes(buf), n + 1, t0))
                del partial[ident]
            else:
                partial[ident] = (t0, total, buf, (sn + 1) & 0xF, n + 1)
    if partial:
        out.problems["incomplete at the end"] = len(partial)
    return out


class UdsCollector:
    """Keeps the diagnostic frames of the chunks a log tool reads (``add`` each chunk in log order)."""

    def __init__(self) -> None:
        self.frames: list[tuple[float, int, bytes]] = []
        self._ids = np.asarray(DIAG_IDS, np.uint32)

    def add(self, chunk: Any) -> None:
        rows = np.flatnonzero(~chunk.is_error & ~chunk.is_remote & ~chunk.is_extended
                              & np.isin(chunk.arbitration_id, self._ids))
        ts, ids = chunk.timestamp, chunk.arbitration_id
        for i in rows.tolist():
            self.frames.append((float(ts[i]), int(ids[i]), chunk.payload(i)))

    def reassemble(self) -> Reassembly:
        return uds_messages(self.frames)


def read_log_frames(path: str | Path, fmt: str | None = None) -> list[tuple[float, int, bytes]]:
    """The diagnostic frames of a log (any format the log tools read)."""
    from tools.problems import Problems
    from tools.readers import read_log

    collector = UdsCollector()
    for chunk in read_log(path, Problems(max_shown=0), fmt=fmt):
        collector.add(chunk)
    return collector.frames


def _dtc_records(body: bytes) -> str:
    items = [f"{dtc_text(int.from_bytes(body[k:k + 3], 'big'))} 0x{body[k + 3]:02X}"
             for k in range(0, len(body) - 3, 4)]
    return ", ".join(items) if items else "none"


def describe(payload: bytes, is_request: bool, functional: bool = False) -> str:
    """One line naming a UDS message: service, sub-function, and what matters of its data."""
    if not payload:
        return "empty"
    sid = payload[0]
    if not is_request and sid == s.NEGATIVE_RESPONSE:
        service = payload[1] if len(payload) > 1 else 0
        code = payload[2] if len(payload) > 2 else 0
        return f"{s.describe_service(service)} negative response: {s.describe_nrc(code)} (0x{code:02X})"
    service = sid if is_request else sid - s.POSITIVE_OFFSET
    name = s.describe_service(service)
    head = f"{name} {'request' + (' (functional)' if functional else '') if is_request else 'positive response'}"
    detail = ""
    if service in WITH_SUBFUNCTION and len(payload) > 1:
        sub = payload[1] & 0x7F
        detail = SUBFUNCTIONS[service].get(sub, f"0x{sub:02X}")
        if payload[1] & 0x80:
            detail += " (no response wanted)"
    if service in (s.READ_DATA_BY_IDENTIFIER, s.WRITE_DATA_BY_IDENTIFIER) and len(payload) >= 3:
        did = int.from_bytes(payload[1:3], "big")
        detail = f"0x{did:04X} {s.DID_NAMES.get(did, '')}".rstrip()
    if service == s.READ_DTC_INFORMATION and not is_request and len(payload) >= 3:
        if payload[1] in (0x02, 0x0A):
            detail += ": " + _dtc_records(payload[3:])
        elif payload[1] in (0x04, 0x06) and len(payload) >= 6:
            code = int.from_bytes(payload[2:5], "big")
            detail += f": {dtc_text(code)} status 0x{payload[5]:02X} ({', '.join(status_words(payload[5]))})"
    if service == s.CLEAR_DIAGNOSTIC_INFORMATION and is_request and len(payload) >= 4:
        group = int.from_bytes(payload[1:4], "big")
        detail = "all DTCs" if group == 0xFFFFFF else dtc_text(group)
    return f"{head}{': ' + detail if detail else ''}"


def uds_counts(reassembly: Reassembly) -> dict[str, Any]:
    """Counts for ``canhil stats``: requests, positive and negative responses per service, NRCs."""
    per: dict[str, dict[str, int]] = {}
    nrcs: dict[str, int] = {}
    for m in reassembly.messages:
        entry = per.setdefault(s.describe_service(m.service), {"request": 0, "positive": 0, "negative": 0})
        entry[m.kind] += 1
        if m.nrc is not None:
            key = s.describe_nrc(m.nrc)
            nrcs[key] = nrcs.get(key, 0) + 1
    return {"frames": reassembly.frames, "messages": len(reassembly.messages),
            "flow_control_frames": reassembly.flow_control, "services": per, "nrcs": nrcs,
            "problems": dict(reassembly.problems)}


def format_counts(counts: dict[str, Any]) -> list[str]:
    """The ``canhil stats`` lines of :func:`uds_counts`."""
    lines = [f"diagnostics (ISO-TP 0x7DF/0x7E0/0x7E8): {counts['frames']} frames, {counts['messages']} UDS "
             f"messages, {counts['flow_control_frames']} flow control frames"]
    for service, c in sorted(counts["services"].items()):
        lines.append(f"  {service:32s} {c['request']:5d} requests {c['positive']:5d} positive "
                     f"{c['negative']:5d} negative")
    if counts["nrcs"]:
        lines.append("  negative responses: " + ", ".join(f"{k} {v}" for k, v in sorted(counts["nrcs"].items())))
    if counts["problems"]:
        lines.append("  ISO-TP problems: " + ", ".join(f"{k} {v}" for k, v in sorted(counts["problems"].items())))
    return lines


def uds_lines(reassembly: Reassembly, t0: float = 0.0) -> list[str]:
    """A listing: time, direction, bytes, description."""
    lines = []
    for m in reassembly.messages:
        arrow = "tester -> ECU" if m.is_request else "ECU -> tester"
        data = m.payload.hex(" ").upper()
        if len(data) > 47:
            data = data[:44] + "..."
        lines.append(f"{m.t - t0:12.6f}  0x{m.arbitration_id:03X}  {arrow}  {data:47s}  {m.describe()}")
    return lines


# -- tables for docs/diagnostics.md (tools/docsync.py renders them) -------------------------

def dtc_table_markdown() -> str:
    """The DTCs the ECU can store, with their monitor's thresholds (section ``diagnostics-dtc-table``)."""
    from ecu.diagnostics.monitors import DTC_SPECS

    lines = ["| DTC | 3-byte | name | failed when | loops | fail / confirm / pass | ageing |",
             "|---|---|---|---|---|---|---|"]
    loops = {"etc": "etc", "pta": "pta", "engine": "traction", "wheels": "traction (smc, optimal-dofsac)",
             "driver": "etc, pta (without --setpoint)"}
    for key, spec in DTC_SPECS.items():
        lines.append(f"| {spec.text} | 0x{spec.code:06X} | {spec.name} | {spec.description} | "
                     f"{loops[key.split('_')[0]]} | {spec.fail_threshold} / {spec.confirm_threshold} / "
                     f"{spec.pass_threshold} | {spec.ageing_threshold} cycles |")
    return "\n".join(lines) + "\n"


def did_table_markdown() -> str:
    """The data identifiers of ReadDataByIdentifier (section ``diagnostics-did-table``)."""
    scaling = {
        s.DID_ACTIVE_SESSION: "1 default, 3 extended", s.DID_SOFTWARE_VERSION: "ASCII, space-padded",
        s.DID_SETPOINT: "u16, 0.01 deg", s.DID_ANGLE: "u16, 0.01 deg",
        s.DID_SPEED: "s16, 0.1 (deg/s; traction: km/h)", s.DID_MODE: "0 INIT, 1 CLOSED_LOOP, 2 FALLBACK",
        s.DID_CONTROL_OUTPUT: "s16, 0.001 (V, valve code or multiplier)",
        s.DID_ESTIMATES: "3 x s16: plate speed 0.1 deg/s, tire force 0.5 N, throttle rate 0.1 deg/s",
        s.DID_TIME: "u32, ms since the ECU started", s.DID_CAL_PLAUSIBILITY: "u16, 0.01 deg (etc)",
        s.DID_CAL_OVERCURRENT: "u16, 0.001 A (etc)",
    }
    lines = ["| DID | name | bytes | encoding | write (0x2E) |", "|---|---|---|---|---|"]
    for did, name in s.DID_NAMES.items():
        rng = s.WRITABLE_DIDS.get(did)
        write = f"extended session, unlocked; {rng[0]:g}..{rng[1]:g}" if rng else "-"
        lines.append(f"| 0x{did:04X} | {name} | {s.DID_SIZES[did]} | {scaling[did]} | {write} |")
    return "\n".join(lines) + "\n"
