"""UDS (ISO 14229-1) identifiers, negative response codes and data identifiers of the ECU."""

from __future__ import annotations

from typing import Final

DIAGNOSTIC_SESSION_CONTROL: Final = 0x10
ECU_RESET: Final = 0x11
CLEAR_DIAGNOSTIC_INFORMATION: Final = 0x14
READ_DTC_INFORMATION: Final = 0x19
READ_DATA_BY_IDENTIFIER: Final = 0x22
SECURITY_ACCESS: Final = 0x27
WRITE_DATA_BY_IDENTIFIER: Final = 0x2E
ROUTINE_CONTROL: Final = 0x31
TESTER_PRESENT: Final = 0x3E
NEGATIVE_RESPONSE: Final = 0x7F
POSITIVE_OFFSET: Final = 0x40

SERVICES: Final = {
    DIAGNOSTIC_SESSION_CONTROL: "DiagnosticSessionControl",
    ECU_RESET: "ECUReset",
    CLEAR_DIAGNOSTIC_INFORMATION: "ClearDiagnosticInformation",
    READ_DTC_INFORMATION: "ReadDTCInformation",
    READ_DATA_BY_IDENTIFIER: "ReadDataByIdentifier",
    SECURITY_ACCESS: "SecurityAccess",
    WRITE_DATA_BY_IDENTIFIER: "WriteDataByIdentifier",
    ROUTINE_CONTROL: "RoutineControl",
    TESTER_PRESENT: "TesterPresent",
    0x23: "ReadMemoryByAddress", 0x28: "CommunicationControl", 0x2F: "InputOutputControlByIdentifier",
    0x34: "RequestDownload", 0x36: "TransferData", 0x37: "RequestTransferExit", 0x85: "ControlDTCSetting",
}

GENERAL_REJECT: Final = 0x10
SERVICE_NOT_SUPPORTED: Final = 0x11
SUBFUNCTION_NOT_SUPPORTED: Final = 0x12
INCORRECT_LENGTH: Final = 0x13
BUSY_REPEAT_REQUEST: Final = 0x21
CONDITIONS_NOT_CORRECT: Final = 0x22
REQUEST_SEQUENCE_ERROR: Final = 0x24
REQUEST_OUT_OF_RANGE: Final = 0x31
SECURITY_ACCESS_DENIED: Final = 0x33
INVALID_KEY: Final = 0x35
EXCEEDED_ATTEMPTS: Final = 0x36
TIME_DELAY_NOT_EXPIRED: Final = 0x37
RESPONSE_PENDING: Final = 0x78
SUBFUNCTION_NOT_SUPPORTED_IN_SESSION: Final = 0x7E
SERVICE_NOT_SUPPORTED_IN_SESSION: Final = 0x7F

NRC: Final = {
    GENERAL_REJECT: "generalReject",
    SERVICE_NOT_SUPPORTED: "serviceNotSupported",
    SUBFUNCTION_NOT_SUPPORTED: "subFunctionNotSupported",
    INCORRECT_LENGTH: "incorrectMessageLengthOrInvalidFormat",
    0x14: "responseTooLong",
    BUSY_REPEAT_REQUEST: "busyRepeatRequest",
    CONDITIONS_NOT_CORRECT: "conditionsNotCorrect",
    REQUEST_SEQUENCE_ERROR: "requestSequenceError",
    REQUEST_OUT_OF_RANGE: "requestOutOfRange",
    SECURITY_ACCESS_DENIED: "securityAccessDenied",
    INVALID_KEY: "invalidKey",
    EXCEEDED_ATTEMPTS: "exceedNumberOfAttempts",
    TIME_DELAY_NOT_EXPIRED: "requiredTimeDelayNotExpired",
    RESPONSE_PENDING: "requestCorrectlyReceived-ResponsePending",
    SUBFUNCTION_NOT_SUPPORTED_IN_SESSION: "subFunctionNotSupportedInActiveSession",
    SERVICE_NOT_SUPPORTED_IN_SESSION: "serviceNotSupportedInActiveSession",
}
SUPPRESSED_ON_FUNCTIONAL: Final = frozenset({SERVICE_NOT_SUPPORTED, SUBFUNCTION_NOT_SUPPORTED, REQUEST_OUT_OF_RANGE,
                                             SUBFUNCTION_NOT_SUPPORTED_IN_SESSION,
                                             SERVICE_NOT_SUPPORTED_IN_SESSION})
"""NRCs an ECU does not send to a functionally addressed request (ISO 14229-1, 7.5)."""

DEFAULT_SESSION: Final = 0x01
PROGRAMMING_SESSION: Final = 0x02
EXTENDED_SESSION: Final = 0x03
SESSIONS: Final = {DEFAULT_SESSION: "default", PROGRAMMING_SESSION: "programming", EXTENDED_SESSION: "extended"}

# data identifiers
DID_ACTIVE_SESSION: Final = 0xF186
DID_SOFTWARE_VERSION: Final = 0xF195
DID_SETPOINT: Final = 0xF400
DID_ANGLE: Final = 0xF401
DID_SPEED: Final = 0xF402
DID_MODE: Final = 0xF403
DID_CONTROL_OUTPUT: Final = 0xF404
DID_ESTIMATES: Final = 0xF405
DID_TIME: Final = 0xF40F
DID_CAL_PLAUSIBILITY: Final = 0xF1A0
DID_CAL_OVERCURRENT: Final = 0xF1A1
SOFTWARE_VERSION_LENGTH: Final = 16
SNAPSHOT_DIDS: Final = (DID_SETPOINT, DID_ANGLE, DID_SPEED, DID_MODE, DID_TIME)
"""The identifiers of the snapshot record (record 0x01), in order."""

DID_SIZES: Final = {
    DID_ACTIVE_SESSION: 1, DID_SOFTWARE_VERSION: SOFTWARE_VERSION_LENGTH, DID_SETPOINT: 2, DID_ANGLE: 2,
    DID_SPEED: 2, DID_MODE: 1, DID_CONTROL_OUTPUT: 2, DID_ESTIMATES: 6, DID_TIME: 4,
    DID_CAL_PLAUSIBILITY: 2, DID_CAL_OVERCURRENT: 2,
}
DID_NAMES: Final = {
    DID_ACTIVE_SESSION: "ActiveDiagnosticSession", DID_SOFTWARE_VERSION: "SoftwareVersion",
    DID_SETPOINT: "Setpoint", DID_ANGLE: "Angle", DID_SPEED: "SpeedEstimate", DID_MODE: "Mode",
    DID_CONTROL_OUTPUT: "ControlOutput", DID_ESTIMATES: "Estimates", DID_TIME: "TimeSinceStart",
    DID_CAL_PLAUSIBILITY: "CalPlausibilityLimit", DID_CAL_OVERCURRENT: "CalOverCurrentLimit",
}
WRITABLE_DIDS: Final = {DID_CAL_PLAUSIBILITY: (0.5, 10.0), DID_CAL_OVERCURRENT: (1.0, 20.0)}
"""Calibration identifiers 0x2E writes, with their physical range (deg, A)."""

RID_LIMP_HOME_CHECK: Final = 0x0200
ROUTINES: Final = {RID_LIMP_HOME_CHECK: "LimpHomeSpringCheck"}

SECURITY_CONSTANT: Final = 0x4C494D50
"""The key of SecurityAccess level 1: ``rotl32(seed, 7) ^ 0x4C494D50`` ("LIMP")."""


def security_key(seed: int) -> int:
    """The key the ECU expects for ``seed`` (SecurityAccess 0x27, level 0x01/0x02)."""
    seed &= 0xFFFFFFFF
    return (((seed << 7) | (seed >> 25)) & 0xFFFFFFFF) ^ SECURITY_CONSTANT


def describe_nrc(code: int) -> str:
    return NRC.get(code, f"NRC 0x{code:02X}")


def describe_service(sid: int) -> str:
    return SERVICES.get(sid, f"service 0x{sid:02X}")


def decode_did(did: int, data: bytes) -> float | str | tuple[float, ...]:
    """The physical value of a data identifier's bytes (as :class:`UdsServer` encodes them)."""
    if did == DID_SOFTWARE_VERSION:
        return data.decode("ascii", "replace").rstrip()
    if did in (DID_SETPOINT, DID_ANGLE, DID_CAL_PLAUSIBILITY):
        return int.from_bytes(data[:2], "big") * 0.01
    if did == DID_SPEED:
        return int.from_bytes(data[:2], "big", signed=True) * 0.1
    if did in (DID_MODE, DID_ACTIVE_SESSION):
        return float(data[0])
    if did == DID_CONTROL_OUTPUT:
        return int.from_bytes(data[:2], "big", signed=True) * 0.001
    if did == DID_CAL_OVERCURRENT:
        return int.from_bytes(data[:2], "big") * 0.001
    if did == DID_TIME:
        return float(int.from_bytes(data[:4], "big"))
    if did == DID_ESTIMATES:
        return (int.from_bytes(data[0:2], "big", signed=True) * 0.1,
                int.from_bytes(data[2:4], "big", signed=True) * 0.5,
                int.from_bytes(data[4:6], "big", signed=True) * 0.1)
    raise KeyError(did)
