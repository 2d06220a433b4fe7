"""Diagnostic scenarios: a tester on ISO-TP/UDS beside the 1 ms throttle loop.

``diag_dtc_sensor_fault``: every ``ETC_Sensor`` frame is corrupted for 300 ms; a
scripted tester (:class:`canhil.isotp.tester.DiagTesterNode`) reads the DTCs
during the fault (U1100-83 pending, not yet confirmed), after it (confirmed),
reads the snapshot and extended data, clears, and reads twice more (nothing).
``diag_session_timeout``: the tester opens the extended session, keeps it with
one TesterPresent, then stays silent; the session is still extended 4.9 s after
the last request and back to default 5.1 s after it (S3 = 5 s).

Everything is judged from the log: the UDS messages are reassembled from the
ISO-TP frames (:mod:`tools.uds`), the snapshot is compared with the sensor
frames, ``ECU_Status`` and ``Driver_Cmd`` at the failure time, and the loop is
checked undisturbed: no ``ETC_Cmd`` period beyond 1 ms plus one frame (a
diagnostic frame of the lowest-priority ids can hold a 1 ms frame back by at
most the frame already on the bus: 135 bits = 270 us), no loop overrun reported,
bus load within the limit, and the tracking error within 5 % of the same run
without a tester (the baseline ``no-diag``: same ECU with its server, no requests).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from canhil.buslog import VIRTUAL_EPOCH
from canhil.isotp.tester import DiagTesterNode
from canhil.node import Node
from canhil.runner.scenario import RunConfig, RunResult, Scenario, Verdict, register
from ecu.diagnostics import attach_diagnostics
from ecu.diagnostics import services as s
from ecu.diagnostics.dtc import CONFIRMED_DTC, DTC_PERIOD_S, PENDING_DTC, TEST_FAILED
from ecu.diagnostics.monitors import DTC_SPECS
from hil_tests import etc_scenarios as etc
from hil_tests.common import bus_verdicts, controller_of, fused_throttle, log_of, metric_of
from hil_tests.logdata import LogData
from hil_tests.tester import steps
from tools.uds import UdsMessage, read_log_frames, uds_messages

CRC_DTC = DTC_SPECS["etc_crc"]
CRC_CODE = CRC_DTC.code
HOLD_DEG = 30.0
FRAME_MAX_S = 135 / 500_000
"""Longest 8-byte classic frame with stuffing and intermission at 500 kbit/s (the blocking a 1 ms frame can meet)."""
TRACKING_MARGIN = 0.05
"""The tracking error may differ by this share from the run without diagnostic requests ..."""
TRACKING_RESOLUTION_DEG = 0.01
"""... or by the truth angle's bus resolution (``Plant_TruthThrottle.PlateAngle``, 0.01 deg), whichever is
larger: a held plate's RMS error is a few hundredths of a degree, and 5 % of that is below what the log
can resolve (a diagnostic frame that shifts one sensor frame by a frame time flips a hold decision)."""
NO_DIAG = "no-diag"
TIME_DID_RESOLUTION_S = 0.001
"""The snapshot's TimeSinceStart counts whole milliseconds (floored)."""

FAULT_START_S = 0.5
FAULT_END_S = 0.8
SENSOR_FAULT = f"corrupt:id=ETC_Sensor,p=1,start={FAULT_START_S},end={FAULT_END_S}"
DTC_BYTES = CRC_CODE.to_bytes(3, "big")
SENSOR_SCRIPT = (
    (0.20, b"\x19\x02\x2f"),  # before: nothing
    (0.56, b"\x19\x02\x2f"),  # during, after the failed threshold, before the confirmation
    (1.20, b"\x19\x02\x2f"),  # after: confirmed, testFailed cleared
    (1.25, b"\x19\x04" + DTC_BYTES + b"\x01"),
    (1.30, b"\x19\x06" + DTC_BYTES + b"\xff"),
    (1.40, b"\x14\xff\xff\xff"),
    (1.50, b"\x19\x02\x2f"),  # cleared
    (2.50, b"\x19\x02\x2f"),  # the fault is gone: stays cleared
)
SENSOR_DURATION_S = 3.0

S3_S = 5.0
S3_MARGIN_S = 0.1
T_PRESENT_S = 2.0
T_KEPT_S = T_PRESENT_S + S3_S - S3_MARGIN_S
"""4.9 s after the TesterPresent: still extended (this request restarts S3)."""
T_LOST_S = T_KEPT_S + S3_S + S3_MARGIN_S
"""5.1 s after the previous request: back to default."""
SESSION_SCRIPT = (
    (0.2, b"\x10\x03"),
    (0.3, b"\x22\xf1\x86"),
    (T_PRESENT_S, b"\x3e\x00"),
    (T_KEPT_S, b"\x22\xf1\x86"),
    (T_LOST_S, b"\x22\xf1\x86"),
)
SESSION_DURATION_S = 12.5


def _nodes(config: RunConfig, script: Sequence[tuple[float, bytes]]) -> list[Node]:
    """Plant, ECU (SMC, with its UDS server), driver and the diagnostic tester; ``no-diag``: a silent tester."""
    quiet = controller_of(config, "smc") == NO_DIAG
    nodes = etc.etc_nodes(replace(config, controller="smc") if quiet else config,
                          steps([0.0, 0.05], [etc.LIMP_HOME_DEG, HOLD_DEG]))
    attach_diagnostics(nodes[1])
    return [*nodes, DiagTesterNode(config.net(), () if quiet else script)]


def build_sensor_fault(config: RunConfig) -> list[Node]:
    return _nodes(config, SENSOR_SCRIPT)


def build_session_timeout(config: RunConfig) -> list[Node]:
    return _nodes(config, SESSION_SCRIPT)


# -- judging ----------------------------------------------------------------------

def _exchanges(log: LogData, path: Path) -> list[tuple[UdsMessage, UdsMessage | None]]:
    """Each request with its final response (after any 0x78), times relative to the log's start."""
    offset = log.t0
    messages = uds_messages(read_log_frames(path)).messages
    out: list[tuple[UdsMessage, UdsMessage | None]] = []
    for m in messages:
        m.t -= offset
        m.t_first -= offset
        if m.is_request:
            out.append((m, None))
        elif out and out[-1][1] is None and not (m.kind == "negative" and m.nrc == s.RESPONSE_PENDING):
            out[-1] = (out[-1][0], m)
    return out


def _dtcs(response: UdsMessage | None) -> dict[int, int]:
    if response is None or response.payload[:2] != b"\x59\x02":
        return {}
    body = response.payload[3:]
    return {int.from_bytes(body[k:k + 3], "big"): body[k + 3] for k in range(0, len(body) - 3, 4)}


def loop_verdicts(log: LogData, config: RunConfig, exclude: Sequence[tuple[float, float]] = ()) -> tuple[
        list[Verdict], dict[str, float]]:
    """The 1 ms loop undisturbed: ETC_Cmd periods, overruns, bus load and the usual bus checks."""
    cmd = log["ETC_Cmd"]
    period = etc.etc_period_s(config)
    keep = np.ones(cmd.t.size - 1, bool) if cmd.t.size > 1 else np.zeros(0, bool)
    for a, b in exclude:
        keep &= ~((cmd.t[1:] > a) & (cmd.t[:-1] < b))
    periods = np.diff(cmd.t)[keep] if cmd.t.size > 1 else np.zeros(0)
    worst = float(np.max(np.abs(periods - period))) if periods.size else math.nan
    overruns = float(np.max(log["ECU_Status"]["LoopOverruns"])) if log["ECU_Status"].t.size else math.nan
    diag = [n for n in ("Diag_Request", "Diag_Response", "Diag_Functional") if n in log.messages]
    diag_frames = sum(log[n].t.size for n in diag)
    verdicts = [
        Verdict("ETC_Cmd period deviation (worst, outside the fault)", worst, "<=", FRAME_MAX_S, "s"),
        Verdict("ECU loop overruns reported", overruns, "<=", 0),
    ]
    faulted = {"ETC_Sensor"} if exclude else set()
    bus, bus_m = bus_verdicts(log, config, etc.LOOP_MESSAGES, faulted=faulted)
    return [*verdicts, *bus], {**bus_m, "diag_frames": float(diag_frames)}


def _tracking_rms(log: LogData, windows: Sequence[tuple[float, float]]) -> float:
    t, fused = fused_throttle(log)
    sel = np.zeros(t.size, bool)
    for a, b in windows:
        sel |= (t >= a) & (t < b)
    return float(np.sqrt(np.mean((fused[sel] - HOLD_DEG) ** 2))) if sel.any() else math.nan


def judge_sensor_fault(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    windows = [(0.2, FAULT_START_S), (FAULT_END_S + 0.3, log.duration)]
    metrics = {"tracking_rms_deg": _tracking_rms(log, windows)}
    loop, loop_m = loop_verdicts(log, config, exclude=[(FAULT_START_S - 0.002, FAULT_END_S + 0.3)])
    if config.controller == NO_DIAG:
        return loop, {**metrics, **loop_m}
    ex = _exchanges(log, log_path)
    answered = [(q, r) for q, r in ex if r is not None]
    negative = [r for _, r in answered if r is not None and r.kind == "negative"]
    reads = [_dtcs(r) for q, r in answered if q.payload == b"\x19\x02\x2f"]
    reads += [{}] * (5 - len(reads))
    before, during, after, cleared, later = reads[:5]
    st_during, st_after = during.get(CRC_CODE, 0), after.get(CRC_CODE, 0)
    snap = next((r.payload for q, r in answered if q.payload[:2] == b"\x19\x04" and r is not None), b"")
    ext = next((r.payload for q, r in answered if q.payload[:2] == b"\x19\x06" and r is not None), b"")
    # the snapshot: DIDs in order (see ecu.diagnostics.services.SNAPSHOT_DIDS)
    values: dict[int, bytes] = {}
    pos = 8
    for _ in range(snap[7] if len(snap) > 7 else 0):
        did = int.from_bytes(snap[pos:pos + 2], "big")
        size = s.DID_SIZES[did]
        values[did] = snap[pos + 2:pos + 2 + size]
        pos += 2 + size
    snap_t = (int.from_bytes(values[s.DID_TIME], "big") * 1e-3 - (log.t0 - VIRTUAL_EPOCH)
              if s.DID_TIME in values else math.nan)
    bad = log["ETC_Sensor"].error_t
    first_bad = float(bad[0]) if bad.size else math.nan
    # the debounce: fail_threshold failed 10 ms evaluations, the first within one period of the first bad frame
    debounce_s = CRC_DTC.fail_threshold * DTC_PERIOD_S
    t_s, fused = fused_throttle(log)
    good_before = t_s[t_s < first_bad]
    angle_log = float(fused[t_s < first_bad][-1]) if good_before.size else math.nan
    setpoint_log = float(log.sample("Driver_Cmd", "ThrottleSetpoint", np.array([snap_t]))[0])
    mode_log = float(log.sample("ECU_Status", "Mode", np.array([snap_t + 0.0101]))[0])  # the next status frame
    speed_log = float(log.sample("ECU_Estimates", "PlateSpeedEstimate", np.array([snap_t + 0.0101]))[0])

    def dec(did: int) -> float:
        return float(s.decode_did(did, values[did])) if did in values else math.nan  # type: ignore[arg-type]

    ext_records = {ext[k]: ext[k + 1] for k in range(6, len(ext) - 1, 2)}
    verdicts = [
        Verdict("snapshot time after the first bad frame", snap_t - first_bad, "<=", debounce_s, "s"),
        Verdict("requests answered", len(answered), ">=", len(SENSOR_SCRIPT)),
        Verdict("negative responses", len(negative), "<=", 0),
        Verdict("DTCs before the fault", len(before), "<=", 0),
        Verdict("during the fault: U1100-83 testFailed and pending", float(st_during & (TEST_FAILED | PENDING_DTC)
                                                                         == TEST_FAILED | PENDING_DTC), ">=", 1),
        Verdict("during the fault, before the debounce to confirmed: not confirmed",
                float(bool(st_during & CONFIRMED_DTC)), "<=", 0),
        Verdict("after the fault: confirmed, testFailed cleared",
                float(bool(st_after & CONFIRMED_DTC) and not st_after & TEST_FAILED), ">=", 1),
        Verdict("only U1100-83 stored", len(after), "<=", 1),
        Verdict("snapshot time not before the debounce", snap_t - first_bad, ">=",
                debounce_s - DTC_PERIOD_S - TIME_DID_RESOLUTION_S, "s"),
        Verdict("snapshot setpoint vs Driver_Cmd", abs(dec(s.DID_SETPOINT) - setpoint_log), "<=", 0.01, "deg"),
        Verdict("snapshot angle vs the last good ETC_Sensor (fused)", abs(dec(s.DID_ANGLE) - angle_log), "<=",
                0.01, "deg"),
        Verdict("snapshot mode vs ECU_Status", abs(dec(s.DID_MODE) - mode_log), "<=", 0),
        Verdict("snapshot speed vs ECU_Estimates", abs(dec(s.DID_SPEED) - speed_log), "<=", 0.1, "deg/s"),
        Verdict("extended data: occurrences", float(ext_records.get(1, -1)), ">=", 1),
        Verdict("DTCs right after the clear", len(cleared), "<=", 0),
        Verdict("DTCs 1 s after the clear (fault absent)", len(later), "<=", 0),
    ]
    metrics.update({"first_bad_frame_s": first_bad, "snapshot_s": snap_t, "snapshot_angle_deg": dec(s.DID_ANGLE),
                    "log_angle_deg": angle_log, "status_during": float(st_during),
                    "status_after": float(st_after)})
    return [*loop[:1], *verdicts, *loop[1:]], {**metrics, **loop_m}


def judge_session_timeout(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    metrics = {"tracking_rms_deg": _tracking_rms(log, [(0.2, log.duration)])}
    loop, loop_m = loop_verdicts(log, config)
    if config.controller == NO_DIAG:
        return loop, {**metrics, **loop_m}
    ex = _exchanges(log, log_path)
    sessions = [(q.t, r.payload[3] if r is not None and r.payload[:3] == b"\x62\xf1\x86" else -1)
                for q, r in ex if q.payload == b"\x22\xf1\x86"]
    sessions += [(math.nan, -1)] * (3 - len(sessions))
    opened = next((r for q, r in ex if q.payload == b"\x10\x03"), None)
    p2 = int.from_bytes(opened.payload[2:4], "big") if opened is not None else -1
    times = [q.t for q, _ in ex]

    def since_previous(t: float) -> float:
        earlier = [x for x in times if x < t]
        return t - earlier[-1] if earlier else math.nan

    gap_kept = since_previous(sessions[1][0])
    gap_lost = since_previous(sessions[2][0])
    verdicts = [
        Verdict("extended session opened (P2 announced)", float(p2), ">=", 1, "ms"),
        Verdict("session right after opening (3 = extended)", float(sessions[0][1]), ">=", s.EXTENDED_SESSION),
        Verdict(f"session {gap_kept:.2f} s after the last request: extended", float(sessions[1][1]), ">=",
                s.EXTENDED_SESSION),
        Verdict(f"session {gap_lost:.2f} s after the last request: default", float(sessions[2][1]), "<=",
                s.DEFAULT_SESSION),
        Verdict("S3 bracket: silence kept", gap_kept, "<", S3_S, "s"),
        Verdict("S3 bracket: silence lost", gap_lost, ">", S3_S, "s"),
    ]
    return [*loop[:1], *verdicts, *loop[1:]], {**metrics, **loop_m, "s3_kept_s": gap_kept, "s3_lost_s": gap_lost}


def compare_tracking(main: RunResult, baselines: Sequence[RunResult], config: RunConfig) -> list[Verdict]:
    quiet = next((b for b in baselines if b.controller == NO_DIAG), None)
    if quiet is None:
        return []
    with_diag = metric_of(main, "tracking_rms_deg")
    without = metric_of(quiet, "tracking_rms_deg")
    return [Verdict("tracking error RMS vs the run without diagnostic requests (difference)",
                    abs(with_diag - without), "<=", max(TRACKING_MARGIN * without, TRACKING_RESOLUTION_DEG), "deg")]


DIAG_DTC_SENSOR_FAULT = register(Scenario(
    name="diag_dtc_sensor_fault",
    description="ETC_Sensor corrupted 0.5-0.8 s; a UDS tester reads U1100-83 pending, then confirmed, its snapshot "
                "(matches the log at the failure) and extended data, clears it, and it stays cleared; the 1 ms loop "
                "is undisturbed by the diagnostic traffic",
    duration_s=SENSOR_DURATION_S,
    build=build_sensor_fault,
    judge=judge_sensor_fault,
    controllers=("smc", NO_DIAG),
    faults=SENSOR_FAULT,
    realtime_ok=False,
    compare=compare_tracking,
    plot=etc.plot_throttle("diag_dtc_sensor_fault"),
))

DIAG_SESSION_TIMEOUT = register(Scenario(
    name="diag_session_timeout",
    description="a UDS tester opens the extended session, then stays silent: still extended 4.9 s after its last "
                "request, default 5.1 s after it (S3 = 5 s); the 1 ms loop is undisturbed",
    duration_s=SESSION_DURATION_S,
    build=build_session_timeout,
    judge=judge_session_timeout,
    controllers=("smc", NO_DIAG),
    realtime_ok=False,
    compare=compare_tracking,
))
