"""What a udsoncan client needs to talk to canhil's ECU: DID codecs, the security algorithm, sizes.

``udsoncan_config()`` returns a client configuration (``udsoncan.client.Client(conn,
config=...)``) with a codec for every data identifier the ECU serves
(:mod:`ecu.diagnostics.services`), the SecurityAccess key function and the size of
the extended data records. udsoncan is an optional dependency (``pip install
canhil[diag]``).
"""

from __future__ import annotations

import struct
from typing import Any

from ecu.diagnostics import services as s

EXT_RECORD_SIZE = 1
"""Every extended data record (0x01 occurrences, 0x02 ageing, 0x03 failed cycles) is one byte."""


def _codec(fmt: str, scale: float = 1.0) -> Any:
    from udsoncan import DidCodec

    class Scaled(DidCodec):
        def encode(self, value: Any) -> bytes:
            return struct.pack(fmt, round(float(value) / scale))

        def decode(self, payload: bytes) -> Any:
            raw = struct.unpack(fmt, payload)
            return raw[0] * scale if len(raw) == 1 else raw

        def __len__(self) -> int:
            return struct.calcsize(fmt)

    return Scaled()


def _estimates_codec() -> Any:
    from udsoncan import DidCodec

    class Estimates(DidCodec):
        def decode(self, payload: bytes) -> Any:
            return s.decode_did(s.DID_ESTIMATES, payload)

        def __len__(self) -> int:
            return 6

    return Estimates()


def security_algo(level: int, seed: bytes, params: Any = None) -> bytes:
    """udsoncan ``security_algo``: the key of :func:`ecu.diagnostics.security_key`."""
    return s.security_key(int.from_bytes(seed, "big")).to_bytes(4, "big")


def udsoncan_config(**overrides: Any) -> dict[str, Any]:
    """A udsoncan client configuration for canhil's ECU (``overrides`` replace keys)."""
    import udsoncan
    from udsoncan.configs import default_client_config

    config: dict[str, Any] = dict(default_client_config)
    config["data_identifiers"] = {
        s.DID_ACTIVE_SESSION: _codec(">B"),
        s.DID_SOFTWARE_VERSION: udsoncan.AsciiCodec(s.SOFTWARE_VERSION_LENGTH),
        s.DID_SETPOINT: _codec(">H", 0.01), s.DID_ANGLE: _codec(">H", 0.01),
        s.DID_SPEED: _codec(">h", 0.1), s.DID_MODE: _codec(">B"),
        s.DID_CONTROL_OUTPUT: _codec(">h", 0.001), s.DID_ESTIMATES: _estimates_codec(),
        s.DID_TIME: _codec(">I"),
        s.DID_CAL_PLAUSIBILITY: _codec(">H", 0.01), s.DID_CAL_OVERCURRENT: _codec(">H", 0.001),
    }
    config["security_algo"] = security_algo
    config["extended_data_size"] = EXT_RECORD_SIZE
    config.update(overrides)
    return config
