"""The ECU's UDS (ISO 14229-1) server over ISO-TP, with its DTC memory.

:class:`UdsServer` puts an :class:`~canhil.isotp.IsoTpEndpoint` on the ECU node
(physical 0x7E0 -> 0x7E8, functional 0x7DF) and one 10 ms task that evaluates the
fault monitors (:mod:`ecu.diagnostics.monitors`) into the DTC memory
(:mod:`ecu.diagnostics.dtc`), watches the S3 timer and runs the limp-home routine.
Requests are answered in the activation that completes them. It never touches the
control loop's task: with no request, its cost is the two periodic tasks (the
ISO-TP timer returns at once while idle) and the monitors every 10 ms.

Services and sessions (``docs/diagnostics.md`` has the byte layouts):

=====  ==============================  =======================  ===========================
SID    service                         sessions                 notes
=====  ==============================  =======================  ===========================
0x10   DiagnosticSessionControl        all                      0x01 default, 0x03 extended;
                                                                P2 (ms) and P2* (10 ms) back
0x11   ECUReset                        all                      0x01 hard, 0x02 key off/on,
                                                                0x03 soft: new operation cycle
0x14   ClearDiagnosticInformation      all                      group 0xFFFFFF or one DTC
0x19   ReadDTCInformation              all                      0x01, 0x02, 0x04, 0x06, 0x0A
0x22   ReadDataByIdentifier            all                      several DIDs per request
0x27   SecurityAccess                  extended                 level 0x01 seed / 0x02 key
0x2E   WriteDataByIdentifier           extended, unlocked       calibration DIDs
0x31   RoutineControl                  extended                 0x0200 limp-home spring check
0x3E   TesterPresent                   all                      0x00 (0x80: no response)
=====  ==============================  =======================  ===========================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from canhil import __version__
from canhil.isotp import FUNCTIONAL_REQUEST_ID, PHYSICAL_REQUEST_ID, PHYSICAL_RESPONSE_ID, IsoTpEndpoint, IsoTpParams
from canhil.node import NS_PER_S
from ecu.diagnostics import services as s
from ecu.diagnostics.dtc import (
    DTC_PERIOD_S,
    EXT_RECORDS,
    FAILED,
    SNAPSHOT_RECORD,
    STATUS_AVAILABILITY_MASK,
    DtcMemory,
    DtcState,
    Snapshot,
)
from ecu.diagnostics.monitors import Calibration, LoopView, build_monitors


class Nrc(Exception):  # noqa: N818  (an answer, not a failure)
    """A negative response: raised by a service handler, sent as ``7F SID NRC``."""

    def __init__(self, code: int) -> None:
        super().__init__(s.describe_nrc(code))
        self.code = code


@dataclass(frozen=True)
class DiagTiming:
    """Server timing: P2 / P2* (announced in the session response), S3, the routine's limits."""

    p2_s: float = 0.050
    p2_star_s: float = 5.0
    s3_s: float = 5.0
    security_delay_s: float = 10.0
    security_attempts: int = 3
    routine_timeout_s: float = 1.0
    routine_band_deg: float = 1.0
    routine_settle_s: float = 0.05


@dataclass
class RoutineRun:
    started_ns: int
    saved_controller: Any
    in_band_since: int = -1
    done_ns: int = -1
    passed: bool = False
    final_angle: float = math.nan
    last_pending_ns: int = 0


def _u16(value: float, scale: float) -> bytes:
    return min(max(round(value / scale), 0), 0xFFFF).to_bytes(2, "big")


def _s16(value: float, scale: float) -> bytes:
    v = value if math.isfinite(value) else 0.0
    return min(max(round(v / scale), -0x8000), 0x7FFF).to_bytes(2, "big", signed=True)


class UdsServer:
    """The UDS server of an ECU node (:class:`~ecu.node.EcuNode`).

    Parameters
    ----------
    node
        The ECU node; the server declares its receive handler and tasks on it, so build
        it before the runtime starts. ``node.diagnostics`` is set to the server.
    params
        ISO-TP parameters of the ECU's side (our flow control asks for ``blocksize``
        and ``stmin``).
    timing
        P2, P2*, S3 and the routine's limits.
    seed
        Seed of the SecurityAccess seeds (deterministic, as the rest of a virtual run).
    """

    def __init__(self, node: Any, *, params: IsoTpParams | None = None, timing: DiagTiming | None = None,
                 seed: int = 0x1234, phase_s: float = 0.0009) -> None:
        self.node = node
        self.timing = timing or DiagTiming()
        self.view = LoopView(node)
        self.calibration = Calibration(node)
        self.cycle_start_ns = 0
        self.monitors = build_monitors(node, lambda: self.cycle_start_ns, self.calibration)
        self.memory = DtcMemory([m.spec for m in self.monitors])
        self.session = s.DEFAULT_SESSION
        self.unlocked = False
        self._seed_state = seed & 0xFFFFFFFF or 1
        self._seed: int | None = None
        self._failed_keys = 0
        self._locked_until_ns = -1
        self._last_request_ns = 0
        self.routine: RoutineRun | None = None
        self._pending_request: tuple[int, bytes] | None = None
        self._outbox: list[bytes] = []
        self.requests = 0
        self.responses: list[tuple[int, bytes]] = []
        """``(t_ns, response)`` of every response sent (tests read it)."""
        self.resets = 0
        self.session_changes: list[tuple[int, int]] = []
        self.tp = IsoTpEndpoint(node, PHYSICAL_REQUEST_ID, PHYSICAL_RESPONSE_ID, self._on_request,
                                params=params or IsoTpParams(), functional_id=FUNCTIONAL_REQUEST_ID)
        self.task = node.every(DTC_PERIOD_S, self._tick, phase_s=phase_s, name="diagnostics")
        node.diagnostics = self

    # -- time ----------------------------------------------------------------

    def _tick(self, t_ns: int) -> None:
        memory = self.memory
        snapshot: Snapshot | None = None
        for monitor in self.monitors:
            result = monitor.test(t_ns)
            if result == FAILED and snapshot is None:
                v = self.view
                snapshot = Snapshot(t_ns // 1_000_000, v.setpoint, v.angle, v.speed, v.mode)
            memory.report(t_ns, monitor.spec.code, result, snapshot if result == FAILED else None)
        if self.session != s.DEFAULT_SESSION and t_ns - self._last_request_ns > self.timing.s3_s * NS_PER_S:
            self._to_default(t_ns)
        if self.routine is not None and self.routine.done_ns < 0:
            self._routine_step(t_ns)
        if self._outbox and not self.tp.link.transmitting:
            self._respond(t_ns, self._outbox.pop(0))

    def _to_default(self, t_ns: int) -> None:
        if self.routine is not None and self.routine.done_ns < 0:
            self._routine_end(t_ns, passed=False)
        self._set_session(t_ns, s.DEFAULT_SESSION)

    def _set_session(self, t_ns: int, session: int) -> None:
        if session != self.session:
            self.session_changes.append((t_ns, session))
        self.session = session
        self.unlocked = False
        self._seed = None

    # -- requests ------------------------------------------------------------

    def _respond(self, t_ns: int, response: bytes) -> None:
        if self.tp.link.transmitting:
            self._outbox.append(response)
            return
        self.responses.append((t_ns, response))
        self.tp.send(response, t_ns)

    def _on_request(self, t_ns: int, request: bytes, functional: bool) -> None:
        self.requests += 1
        self._last_request_ns = t_ns
        sid = request[0]
        if self._pending_request is not None:
            self._negative(t_ns, sid, s.BUSY_REPEAT_REQUEST, functional)
            return
        try:
            response = self.handle(t_ns, request)
        except Nrc as nrc:
            self._negative(t_ns, sid, nrc.code, functional)
            return
        if response is not None:
            self._respond(t_ns, response)

    def _negative(self, t_ns: int, sid: int, code: int, functional: bool) -> None:
        if functional and code in s.SUPPRESSED_ON_FUNCTIONAL:
            return
        self._respond(t_ns, bytes([s.NEGATIVE_RESPONSE, sid, code]))

    def handle(self, t_ns: int, request: bytes) -> bytes | None:
        """The response to one request (``None``: no response); raises :class:`Nrc`."""
        sid = request[0]
        handler = {
            s.DIAGNOSTIC_SESSION_CONTROL: self._session_control,
            s.ECU_RESET: self._ecu_reset,
            s.CLEAR_DIAGNOSTIC_INFORMATION: self._clear,
            s.READ_DTC_INFORMATION: self._read_dtc,
            s.READ_DATA_BY_IDENTIFIER: self._read_did,
            s.SECURITY_ACCESS: self._security_access,
            s.WRITE_DATA_BY_IDENTIFIER: self._write_did,
            s.ROUTINE_CONTROL: self._routine_control,
            s.TESTER_PRESENT: self._tester_present,
        }.get(sid)
        if handler is None:
            raise Nrc(s.SERVICE_NOT_SUPPORTED)
        if sid in (s.SECURITY_ACCESS, s.WRITE_DATA_BY_IDENTIFIER, s.ROUTINE_CONTROL) \
                and self.session == s.DEFAULT_SESSION:
            raise Nrc(s.SERVICE_NOT_SUPPORTED_IN_SESSION)
        return handler(t_ns, request)

    @staticmethod
    def _subfunction(request: bytes, min_length: int = 2) -> tuple[int, bool]:
        if len(request) < min_length:
            raise Nrc(s.INCORRECT_LENGTH)
        return request[1] & 0x7F, bool(request[1] & 0x80)

    # 0x10
    def _session_control(self, t_ns: int, request: bytes) -> bytes | None:
        sub, suppress = self._subfunction(request)
        if len(request) != 2:
            raise Nrc(s.INCORRECT_LENGTH)
        if sub not in (s.DEFAULT_SESSION, s.EXTENDED_SESSION):
            raise Nrc(s.SUBFUNCTION_NOT_SUPPORTED)
        if self.routine is not None and self.routine.done_ns < 0:
            self._routine_end(t_ns, passed=False)
        self._set_session(t_ns, sub)
        if suppress:
            return None
        p2 = round(self.timing.p2_s * 1000)
        p2_star = round(self.timing.p2_star_s * 100)
        return bytes([0x50, sub]) + p2.to_bytes(2, "big") + p2_star.to_bytes(2, "big")

    # 0x3E
    def _tester_present(self, t_ns: int, request: bytes) -> bytes | None:
        sub, suppress = self._subfunction(request)
        if len(request) != 2:
            raise Nrc(s.INCORRECT_LENGTH)
        if sub != 0:
            raise Nrc(s.SUBFUNCTION_NOT_SUPPORTED)
        return None if suppress else b"\x7e\x00"

    # 0x11
    def _ecu_reset(self, t_ns: int, request: bytes) -> bytes | None:
        sub, suppress = self._subfunction(request)
        if len(request) != 2:
            raise Nrc(s.INCORRECT_LENGTH)
        if sub not in (0x01, 0x02, 0x03):
            raise Nrc(s.SUBFUNCTION_NOT_SUPPORTED)
        if self.routine is not None and self.routine.done_ns < 0:
            self._routine_end(t_ns, passed=False)
        self.reset(t_ns)
        return None if suppress else bytes([0x51, sub])

    def reset(self, t_ns: int) -> None:
        """What an ECU reset does here: the loop restarts (INIT, controller state reset), the session
        returns to default, security locks, and a new operation cycle begins (the DTC memory stays)."""
        node = self.node
        node.mode = "INIT"
        node.reset_controller()
        self._set_session(t_ns, s.DEFAULT_SESSION)
        self._failed_keys = 0
        self.memory.new_operation_cycle(t_ns)
        self.cycle_start_ns = t_ns
        self.resets += 1

    # 0x14
    def _clear(self, t_ns: int, request: bytes) -> bytes:
        if len(request) != 4:
            raise Nrc(s.INCORRECT_LENGTH)
        group = int.from_bytes(request[1:4], "big")
        if group == 0xFFFFFF:
            self.memory.clear(t_ns)
        elif group in self.memory.states:
            self.memory.clear(t_ns, [group])
        else:
            raise Nrc(s.REQUEST_OUT_OF_RANGE)
        return b"\x54"

    # 0x19
    def _read_dtc(self, t_ns: int, request: bytes) -> bytes:
        sub, _ = self._subfunction(request)
        memory = self.memory
        if sub in (0x01, 0x02):
            if len(request) != 3:
                raise Nrc(s.INCORRECT_LENGTH)
            found = memory.by_mask(request[2])
            if sub == 0x01:
                return bytes([0x59, 0x01, STATUS_AVAILABILITY_MASK, 0x01]) + len(found).to_bytes(2, "big")
            return bytes([0x59, 0x02, STATUS_AVAILABILITY_MASK]) + b"".join(
                st.spec.code.to_bytes(3, "big") + bytes([st.status]) for st in found)
        if sub == 0x0A:
            if len(request) != 2:
                raise Nrc(s.INCORRECT_LENGTH)
            return bytes([0x59, 0x0A, STATUS_AVAILABILITY_MASK]) + b"".join(
                st.spec.code.to_bytes(3, "big") + bytes([st.status]) for st in memory)
        if sub in (0x04, 0x06):
            if len(request) != 6:
                raise Nrc(s.INCORRECT_LENGTH)
            code = int.from_bytes(request[2:5], "big")
            record = request[5]
            st = memory.states.get(code)
            if st is None:
                raise Nrc(s.REQUEST_OUT_OF_RANGE)
            head = bytes([0x59, sub]) + code.to_bytes(3, "big") + bytes([st.status])
            if sub == 0x04:
                if record not in (SNAPSHOT_RECORD, 0xFF):
                    raise Nrc(s.REQUEST_OUT_OF_RANGE)
                return head + self._snapshot_record(st)
            if record not in (*EXT_RECORDS, 0xFF):
                raise Nrc(s.REQUEST_OUT_OF_RANGE)
            records = EXT_RECORDS if record == 0xFF else (record,)
            return head + b"".join(bytes([r, memory.extended_data(st, r)]) for r in records)
        raise Nrc(s.SUBFUNCTION_NOT_SUPPORTED)

    def _snapshot_record(self, st: DtcState) -> bytes:
        snap = st.snapshot
        if snap is None:
            return b""
        values = {s.DID_SETPOINT: _u16(snap.setpoint_deg, 0.01), s.DID_ANGLE: _u16(snap.angle_deg, 0.01),
                  s.DID_SPEED: _s16(snap.speed, 0.1), s.DID_MODE: bytes([snap.mode]),
                  s.DID_TIME: min(snap.time_ms, 0xFFFFFFFF).to_bytes(4, "big")}
        return bytes([SNAPSHOT_RECORD, len(s.SNAPSHOT_DIDS)]) + b"".join(
            did.to_bytes(2, "big") + values[did] for did in s.SNAPSHOT_DIDS)

    # 0x22
    def did_value(self, t_ns: int, did: int) -> bytes:
        """The bytes of one data identifier now (raises ``Nrc(0x31)`` for an unknown one)."""
        v = self.view
        if did == s.DID_ACTIVE_SESSION:
            return bytes([self.session])
        if did == s.DID_SOFTWARE_VERSION:
            text = f"canhil {__version__} {v.loop}"
            return text.encode("ascii")[: s.SOFTWARE_VERSION_LENGTH].ljust(s.SOFTWARE_VERSION_LENGTH)
        if did == s.DID_SETPOINT:
            return _u16(v.setpoint, 0.01)
        if did == s.DID_ANGLE:
            return _u16(v.angle, 0.01)
        if did == s.DID_SPEED:
            return _s16(v.speed, 0.1)
        if did == s.DID_MODE:
            return bytes([v.mode])
        if did == s.DID_CONTROL_OUTPUT:
            return _s16(v.control_output, 0.001)
        if did == s.DID_ESTIMATES:
            return (_s16(v.estimate("PlateSpeedEstimate"), 0.1) + _s16(v.estimate("TireForceEstimate"), 0.5)
                    + _s16(v.estimate("ThrottleRateEstimate"), 0.1))
        if did == s.DID_TIME:
            return min(t_ns // 1_000_000, 0xFFFFFFFF).to_bytes(4, "big")
        if did == s.DID_CAL_PLAUSIBILITY and v.loop == "etc":
            return _u16(self.calibration.plausibility_deg, 0.01)
        if did == s.DID_CAL_OVERCURRENT and v.loop == "etc":
            return _u16(self.calibration.overcurrent_a, 0.001)
        raise Nrc(s.REQUEST_OUT_OF_RANGE)

    def _read_did(self, t_ns: int, request: bytes) -> bytes:
        if len(request) < 3 or len(request) % 2 != 1:
            raise Nrc(s.INCORRECT_LENGTH)
        out = bytearray(b"\x62")
        for k in range(1, len(request), 2):
            did = int.from_bytes(request[k:k + 2], "big")
            out += did.to_bytes(2, "big") + self.did_value(t_ns, did)
        return bytes(out)

    # 0x27
    def _next_seed(self) -> int:
        # xorshift32: deterministic, never 0
        x = self._seed_state
        x ^= (x << 13) & 0xFFFFFFFF
        x ^= x >> 17
        x ^= (x << 5) & 0xFFFFFFFF
        self._seed_state = x
        return x

    def _security_access(self, t_ns: int, request: bytes) -> bytes | None:
        sub, suppress = self._subfunction(request)
        if sub not in (0x01, 0x02):
            raise Nrc(s.SUBFUNCTION_NOT_SUPPORTED)
        if sub == 0x01:
            if len(request) != 2:
                raise Nrc(s.INCORRECT_LENGTH)
            if t_ns < self._locked_until_ns:
                raise Nrc(s.TIME_DELAY_NOT_EXPIRED)
            if self.unlocked:
                seed = 0
            else:
                seed = self._seed = self._next_seed()
            return None if suppress else bytes([0x67, 0x01]) + seed.to_bytes(4, "big")
        if len(request) != 6:
            raise Nrc(s.INCORRECT_LENGTH)
        if self._seed is None:
            raise Nrc(s.REQUEST_SEQUENCE_ERROR)
        key = int.from_bytes(request[2:6], "big")
        expected = s.security_key(self._seed)
        self._seed = None
        if key != expected:
            self._failed_keys += 1
            if self._failed_keys >= self.timing.security_attempts:
                self._failed_keys = 0
                self._locked_until_ns = t_ns + round(self.timing.security_delay_s * NS_PER_S)
                raise Nrc(s.EXCEEDED_ATTEMPTS)
            raise Nrc(s.INVALID_KEY)
        self._failed_keys = 0
        self.unlocked = True
        return None if suppress else b"\x67\x02"

    # 0x2E
    def _write_did(self, t_ns: int, request: bytes) -> bytes:
        if len(request) < 3:
            raise Nrc(s.INCORRECT_LENGTH)
        did = int.from_bytes(request[1:3], "big")
        if did not in s.WRITABLE_DIDS or self.view.loop != "etc":
            raise Nrc(s.REQUEST_OUT_OF_RANGE)
        if len(request) != 3 + s.DID_SIZES[did]:
            raise Nrc(s.INCORRECT_LENGTH)
        if not self.unlocked:
            raise Nrc(s.SECURITY_ACCESS_DENIED)
        value = float(s.decode_did(did, request[3:]))  # type: ignore[arg-type]
        lo, hi = s.WRITABLE_DIDS[did]
        if not lo <= value <= hi:
            raise Nrc(s.REQUEST_OUT_OF_RANGE)
        if did == s.DID_CAL_PLAUSIBILITY:
            self.calibration.plausibility_deg = value
        else:
            self.calibration.overcurrent_a = value
        return b"\x6e" + did.to_bytes(2, "big")

    # 0x31
    def _routine_control(self, t_ns: int, request: bytes) -> bytes | None:
        sub, suppress = self._subfunction(request, 4)
        rid = int.from_bytes(request[2:4], "big")
        if sub not in (0x01, 0x02, 0x03):
            raise Nrc(s.SUBFUNCTION_NOT_SUPPORTED)
        if rid != s.RID_LIMP_HOME_CHECK or self.view.loop != "etc":
            raise Nrc(s.REQUEST_OUT_OF_RANGE)
        if len(request) != 4:
            raise Nrc(s.INCORRECT_LENGTH)
        head = bytes([0x71, sub]) + rid.to_bytes(2, "big")
        run = self.routine
        if sub == 0x01:
            if run is not None and run.done_ns < 0:
                raise Nrc(s.REQUEST_SEQUENCE_ERROR)
            node = self.node
            if not node.valid("ETC_Sensor", t_ns):
                raise Nrc(s.CONDITIONS_NOT_CORRECT)
            # the routine owns the motor: the loop runs without its controller (0 V, the
            # spring alone moves the plate), as with --controller none
            self.routine = RoutineRun(t_ns, node.controller, last_pending_ns=t_ns)
            node.controller = None
            self._pending_request = (t_ns, request)
            self._respond(t_ns, bytes([s.NEGATIVE_RESPONSE, s.ROUTINE_CONTROL, s.RESPONSE_PENDING]))
            return None
        if run is None:
            raise Nrc(s.REQUEST_SEQUENCE_ERROR)
        if sub == 0x02:
            if run.done_ns >= 0:
                raise Nrc(s.REQUEST_SEQUENCE_ERROR)
            self._routine_end(t_ns, passed=False)
            return None if suppress else head
        if run.done_ns < 0:
            raise Nrc(s.REQUEST_SEQUENCE_ERROR)
        return head + self._routine_result(run)

    def _routine_result(self, run: RoutineRun) -> bytes:
        duration_ms = (run.done_ns - run.started_ns) // 1_000_000
        return bytes([0x00 if run.passed else 0x01]) + min(duration_ms, 0xFFFF).to_bytes(2, "big") + _u16(
            run.final_angle if math.isfinite(run.final_angle) else 0.0, 0.01)

    def _routine_step(self, t_ns: int) -> None:
        run = self.routine
        assert run is not None
        timing = self.timing
        node = self.node
        angle = self.view.angle
        sensor_ok = node.valid("ETC_Sensor", t_ns)
        limp = float(node.nominal.limp_home_deg)
        if sensor_ok and abs(angle - limp) <= timing.routine_band_deg:
            if run.in_band_since < 0:
                run.in_band_since = t_ns
            if t_ns - run.in_band_since >= timing.routine_settle_s * NS_PER_S:
                run.final_angle = angle
                self._routine_end(t_ns, passed=True)
                return
        else:
            run.in_band_since = -1
        if t_ns - run.started_ns >= timing.routine_timeout_s * NS_PER_S:
            run.final_angle = angle
            self._routine_end(t_ns, passed=False)
            return
        if t_ns - run.last_pending_ns >= 0.5 * timing.p2_star_s * NS_PER_S:
            run.last_pending_ns = t_ns
            self._respond(t_ns, bytes([s.NEGATIVE_RESPONSE, s.ROUTINE_CONTROL, s.RESPONSE_PENDING]))

    def _routine_end(self, t_ns: int, *, passed: bool) -> None:
        run = self.routine
        assert run is not None
        run.done_ns = t_ns
        run.passed = passed
        node = self.node
        node.controller = run.saved_controller
        node.reset_controller()
        pending = self._pending_request
        self._pending_request = None
        if pending is not None:
            request = pending[1]
            head = bytes([0x71, request[1] & 0x7F]) + request[2:4]
            self._respond(t_ns, head + self._routine_result(run))
