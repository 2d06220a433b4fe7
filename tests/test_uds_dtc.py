"""DTC memory: ISO 14229-1 status bits, counter debounce, operation cycles, ageing, clear."""

from __future__ import annotations

import pytest

from ecu.diagnostics.dtc import (
    CONFIRMED_DTC,
    FAILED,
    NOT_TESTED,
    PASSED,
    PENDING_DTC,
    STATUS_AFTER_CLEAR,
    TEST_FAILED,
    TEST_FAILED_SINCE_LAST_CLEAR,
    TEST_FAILED_THIS_OPERATION_CYCLE,
    TEST_NOT_COMPLETED_SINCE_LAST_CLEAR,
    TEST_NOT_COMPLETED_THIS_OPERATION_CYCLE,
    DtcMemory,
    DtcSpec,
    Snapshot,
    dtc_code,
    dtc_text,
    status_words,
)

CODE = 0xD10083


def memory(**kw: int) -> DtcMemory:
    return DtcMemory([DtcSpec(CODE, "ETC_Sensor CRC", "test", **kw)])


def feed(mem: DtcMemory, results: list[int], t0: int = 0) -> None:
    for k, r in enumerate(results):
        mem.report(t0 + k, CODE, r, Snapshot(t0 + k, 1.0, 2.0, 3.0, 2) if r == FAILED else None)


@pytest.mark.parametrize(("text", "code"), [("U1100-83", 0xD10083), ("P2135-00", 0x213500),
                                            ("P2100-19", 0x210019), ("U1200-87", 0xD20087), ("C0A12-3F", 0x4A123F)])
def test_dtc_notation_round_trips(text: str, code: int) -> None:
    assert dtc_code(text) == code and dtc_text(code) == text


def test_debounce_pending_then_confirmed_then_passed() -> None:
    mem = memory(fail_threshold=3, confirm_threshold=6, pass_threshold=-2)
    st = mem.states[CODE]
    assert st.status == STATUS_AFTER_CLEAR == 0x50
    feed(mem, [FAILED, FAILED])
    assert st.status == STATUS_AFTER_CLEAR  # below the failed threshold: nothing yet
    feed(mem, [FAILED], 2)
    assert st.status == (TEST_FAILED | TEST_FAILED_THIS_OPERATION_CYCLE | PENDING_DTC | TEST_FAILED_SINCE_LAST_CLEAR)
    assert st.snapshot is not None and st.snapshot.time_ms == 2 and st.occurrences == 1
    feed(mem, [FAILED, FAILED], 3)
    assert not st.status & CONFIRMED_DTC
    feed(mem, [FAILED], 5)
    assert st.status & CONFIRMED_DTC and st.snapshot.time_ms == 2  # the snapshot of the first failure
    feed(mem, [NOT_TESTED] * 5, 6)
    assert st.status & TEST_FAILED and st.counter == 6  # not tested: no change
    feed(mem, [PASSED], 11)
    assert st.counter == -1 and st.status & TEST_FAILED  # jumped down to 0, then -1; -2 clears testFailed
    feed(mem, [PASSED], 12)
    assert not st.status & TEST_FAILED and st.status & CONFIRMED_DTC and st.status & PENDING_DTC
    assert status_words(st.status) == ["testFailedThisOperationCycle", "pendingDTC", "confirmedDTC",
                                       "testFailedSinceLastClear"]


def test_failures_after_passes_jump_up_to_zero() -> None:
    mem = memory(fail_threshold=3, pass_threshold=-3)
    st = mem.states[CODE]
    feed(mem, [PASSED] * 5 + [FAILED, FAILED])
    assert st.counter == 2 and not st.status & TEST_FAILED
    feed(mem, [FAILED], 7)
    assert st.status & TEST_FAILED
    feed(mem, [PASSED, FAILED, PASSED, FAILED], 8)  # alternating: never 3 in a row either way
    assert st.status & TEST_FAILED and -3 < st.counter < 3


def test_operation_cycles_clear_pending_and_age_confirmed() -> None:
    mem = memory(fail_threshold=1, confirm_threshold=2, pass_threshold=-1, ageing_threshold=2)
    st = mem.states[CODE]
    feed(mem, [FAILED, FAILED, PASSED, PASSED, PASSED])
    assert st.status & CONFIRMED_DTC and not st.status & TEST_FAILED
    mem.new_operation_cycle(10)  # the cycle failed: pending stays, no ageing
    assert st.status & PENDING_DTC and st.status & TEST_NOT_COMPLETED_THIS_OPERATION_CYCLE
    assert not st.status & TEST_FAILED_THIS_OPERATION_CYCLE and st.failed_cycles == 1 and st.ageing == 0
    mem.new_operation_cycle(20)  # nothing tested in that cycle: no change
    assert st.status & PENDING_DTC and st.ageing == 0
    feed(mem, [PASSED], 30)
    mem.new_operation_cycle(40)  # passed, not failed: pending cleared, aged once
    assert not st.status & PENDING_DTC and st.status & CONFIRMED_DTC and st.ageing == 1
    feed(mem, [PASSED], 50)
    mem.new_operation_cycle(60)
    assert not st.status & CONFIRMED_DTC and st.ageing == 2  # aged out
    assert st.status & TEST_FAILED_SINCE_LAST_CLEAR  # history stays until a clear


def test_clear_resets_status_counters_and_snapshot() -> None:
    mem = memory(fail_threshold=1)
    feed(mem, [FAILED] * 3)
    st = mem.states[CODE]
    assert mem.by_mask(0x2F) == [st]
    mem.clear(100)
    assert st.status == STATUS_AFTER_CLEAR and st.snapshot is None and st.occurrences == 0
    assert mem.by_mask(0x2F) == [] and mem.by_mask(TEST_NOT_COMPLETED_SINCE_LAST_CLEAR) == [st]
    assert st.history[-1] == (100, STATUS_AFTER_CLEAR)
