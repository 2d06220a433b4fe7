"""Diagnostic trouble codes: ISO 14229-1 status bits, counter debounce, operation cycles, ageing.

Each :class:`DtcSpec` is fed one test result per evaluation (every
``DTC_PERIOD_S``): ``FAILED``, ``PASSED`` or ``NOT_TESTED`` (the monitor's
enable conditions do not hold). A counter debounces them (AUTOSAR Dem's
counter-based debounce with jump-up and jump-down to 0): ``+1`` per failed
result, ``-1`` per passed one, a failed result after passed ones starting from 0
and a passed one after failed ones likewise, held between ``pass_threshold`` and
``confirm_threshold``. So ``fail_threshold`` failed results in a row fail the test
and ``-pass_threshold`` passed results in a row pass it.

* the counter reaching ``fail_threshold`` is a *failed* test: ``testFailed``,
  ``testFailedThisOperationCycle``, ``testFailedSinceLastClear`` and ``pendingDTC``
  are set, and the first failure since the last clear takes the snapshot record;
* the counter reaching ``confirm_threshold`` (the fault persisted) sets ``confirmedDTC``;
* the counter falling to ``pass_threshold`` is a *passed* test: ``testFailed`` is cleared.

Any completed test (failed or passed) clears ``testNotCompletedThisOperationCycle``
and ``testNotCompletedSinceLastClear``. At the start of an operation cycle
(:meth:`DtcMemory.new_operation_cycle`: power-on and every ECUReset) the
``...ThisOperationCycle`` bits restart; ``pendingDTC`` is cleared after a cycle
whose test completed without a failure, and such a cycle ages a confirmed DTC:
after ``ageing_threshold`` of them ``confirmedDTC`` is cleared (the DTC is aged
out). ClearDiagnosticInformation sets the status to ``0x50`` (the two
``testNotCompleted`` bits) and erases counters and snapshots.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Final

TEST_FAILED: Final = 0x01
TEST_FAILED_THIS_OPERATION_CYCLE: Final = 0x02
PENDING_DTC: Final = 0x04
CONFIRMED_DTC: Final = 0x08
TEST_NOT_COMPLETED_SINCE_LAST_CLEAR: Final = 0x10
TEST_FAILED_SINCE_LAST_CLEAR: Final = 0x20
TEST_NOT_COMPLETED_THIS_OPERATION_CYCLE: Final = 0x40
WARNING_INDICATOR_REQUESTED: Final = 0x80
STATUS_AVAILABILITY_MASK: Final = 0x7F
"""Every status bit but warningIndicatorRequested (the ECU drives no lamp)."""
STATUS_AFTER_CLEAR: Final = TEST_NOT_COMPLETED_SINCE_LAST_CLEAR | TEST_NOT_COMPLETED_THIS_OPERATION_CYCLE
STATUS_BITS: Final = (
    (TEST_FAILED, "testFailed"),
    (TEST_FAILED_THIS_OPERATION_CYCLE, "testFailedThisOperationCycle"),
    (PENDING_DTC, "pendingDTC"),
    (CONFIRMED_DTC, "confirmedDTC"),
    (TEST_NOT_COMPLETED_SINCE_LAST_CLEAR, "testNotCompletedSinceLastClear"),
    (TEST_FAILED_SINCE_LAST_CLEAR, "testFailedSinceLastClear"),
    (TEST_NOT_COMPLETED_THIS_OPERATION_CYCLE, "testNotCompletedThisOperationCycle"),
    (WARNING_INDICATOR_REQUESTED, "warningIndicatorRequested"),
)

NOT_TESTED: Final = 0
PASSED: Final = 1
FAILED: Final = 2

DTC_PERIOD_S: Final = 0.010
"""The monitors are evaluated and debounced every 10 ms."""
SNAPSHOT_RECORD: Final = 0x01
EXT_OCCURRENCE: Final = 0x01
"""Extended data record 0x01: occurrence counter (times ``testFailed`` went 0 -> 1 since the last clear)."""
EXT_AGEING: Final = 0x02
"""Extended data record 0x02: ageing counter (operation cycles without a failure since the last one)."""
EXT_FAILED_CYCLES: Final = 0x03
"""Extended data record 0x03: operation cycles in which the test failed, since the last clear."""
EXT_RECORDS: Final = (EXT_OCCURRENCE, EXT_AGEING, EXT_FAILED_CYCLES)


def dtc_text(code: int) -> str:
    """A 3-byte DTC in SAE J2012 notation with its failure type: ``0xD10083`` -> ``U1100-83``."""
    high = code >> 16
    letter = "PCBU"[high >> 6]
    return f"{letter}{(high >> 4) & 0x3}{high & 0xF:X}{(code >> 8) & 0xFF:02X}-{code & 0xFF:02X}"


def dtc_code(text: str) -> int:
    """Inverse of :func:`dtc_text`: ``U1100-83`` -> ``0xD10083``."""
    t = text.strip().upper()
    base, _, ftb = t.partition("-")
    if len(base) != 5 or base[0] not in "PCBU" or base[1] not in "0123":
        raise ValueError(f"{text!r} is not a DTC like P2135-00")
    high = "PCBU".index(base[0]) << 6 | int(base[1]) << 4 | int(base[2], 16)
    return high << 16 | int(base[3:5], 16) << 8 | (int(ftb, 16) if ftb else 0)


@dataclass(frozen=True)
class DtcSpec:
    """One DTC: number, meaning, and its debounce and ageing thresholds (in evaluations / cycles)."""

    code: int
    name: str
    description: str
    fail_threshold: int = 3
    confirm_threshold: int = 20
    pass_threshold: int = -3
    ageing_threshold: int = 3

    @property
    def text(self) -> str:
        return dtc_text(self.code)


@dataclass
class Snapshot:
    """What the ECU saw when the DTC first failed (since the last clear)."""

    time_ms: int
    setpoint_deg: float
    angle_deg: float
    speed: float
    mode: int


@dataclass
class DtcState:
    spec: DtcSpec
    status: int = STATUS_AFTER_CLEAR
    counter: int = 0
    occurrences: int = 0
    ageing: int = 0
    failed_cycles: int = 0
    snapshot: Snapshot | None = None
    completed_this_cycle: bool = False
    failed_this_cycle: bool = False
    history: list[tuple[int, int]] = field(default_factory=list)
    """``(t_ns, status)`` at every status change (for tests and the HIL verdicts' metrics)."""

    def _set(self, t_ns: int, status: int) -> None:
        if status != self.status:
            self.status = status
            self.history.append((t_ns, status))


class DtcMemory:
    """The DTCs of one ECU and their status."""

    def __init__(self, specs: list[DtcSpec]) -> None:
        self.states: dict[int, DtcState] = {s.code: DtcState(s) for s in specs}
        self.operation_cycles = 1

    def __iter__(self) -> Iterator[DtcState]:
        return iter(self.states.values())

    def report(self, t_ns: int, code: int, result: int, snapshot: Snapshot | None = None) -> None:
        """One test result of ``code`` at ``t_ns``; ``snapshot`` is stored at the first failure."""
        if result == NOT_TESTED:
            return
        st = self.states[code]
        spec = st.spec
        if result == FAILED:
            st.counter = min(max(st.counter, 0) + 1, spec.confirm_threshold)
        else:
            st.counter = max(min(st.counter, 0) - 1, spec.pass_threshold)
        status = st.status
        if st.counter >= spec.fail_threshold:
            if not status & TEST_FAILED:
                st.occurrences = min(st.occurrences + 1, 255)
            if st.snapshot is None and snapshot is not None:
                st.snapshot = snapshot
            status |= (TEST_FAILED | TEST_FAILED_THIS_OPERATION_CYCLE | TEST_FAILED_SINCE_LAST_CLEAR
                       | PENDING_DTC)
            status &= ~(TEST_NOT_COMPLETED_SINCE_LAST_CLEAR | TEST_NOT_COMPLETED_THIS_OPERATION_CYCLE)
            st.failed_this_cycle = True
            st.completed_this_cycle = True
            st.ageing = 0
            if st.counter >= spec.confirm_threshold:
                status |= CONFIRMED_DTC
        elif st.counter <= spec.pass_threshold:
            status &= ~TEST_FAILED
            status &= ~(TEST_NOT_COMPLETED_SINCE_LAST_CLEAR | TEST_NOT_COMPLETED_THIS_OPERATION_CYCLE)
            st.completed_this_cycle = True
        st._set(t_ns, status)

    def new_operation_cycle(self, t_ns: int) -> None:
        """End the current operation cycle and start the next (power-on, ECUReset)."""
        self.operation_cycles += 1
        for st in self.states.values():
            status = st.status
            if st.failed_this_cycle:
                st.failed_cycles = min(st.failed_cycles + 1, 255)
            elif st.completed_this_cycle:
                status &= ~PENDING_DTC
                if status & CONFIRMED_DTC:
                    st.ageing = min(st.ageing + 1, 255)
                    if st.ageing >= st.spec.ageing_threshold:
                        status &= ~CONFIRMED_DTC
            status &= ~TEST_FAILED_THIS_OPERATION_CYCLE
            status |= TEST_NOT_COMPLETED_THIS_OPERATION_CYCLE
            st.completed_this_cycle = False
            st.failed_this_cycle = False
            st._set(t_ns, status)

    def clear(self, t_ns: int, codes: list[int] | None = None) -> None:
        """ClearDiagnosticInformation of ``codes`` (all when ``None``)."""
        for st in self.states.values():
            if codes is None or st.spec.code in codes:
                st.counter = 0
                st.occurrences = 0
                st.ageing = 0
                st.failed_cycles = 0
                st.snapshot = None
                st.completed_this_cycle = False
                st.failed_this_cycle = False
                st._set(t_ns, STATUS_AFTER_CLEAR)

    def by_mask(self, mask: int) -> list[DtcState]:
        """The DTCs whose status has a bit of ``mask`` set (ReadDTCInformation 0x01 / 0x02)."""
        m = mask & STATUS_AVAILABILITY_MASK
        return [st for st in self.states.values() if st.status & m]

    def extended_data(self, st: DtcState, record: int) -> int:
        if record == EXT_OCCURRENCE:
            return st.occurrences
        if record == EXT_AGEING:
            return st.ageing
        return st.failed_cycles


def status_words(status: int) -> list[str]:
    """The names of the bits set in ``status``."""
    return [name for bit, name in STATUS_BITS if status & bit]
