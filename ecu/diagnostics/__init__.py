"""Diagnostics of the ECU: a UDS (ISO 14229-1) server over ISO-TP and DTCs from its fault monitors.

``attach_diagnostics(node)`` puts a :class:`UdsServer` on an ECU node (before the
runtime starts) and returns it; without it the ECU has no diagnostics and pays
nothing. ``docs/diagnostics.md`` lists the services, data identifiers and DTCs.
"""

from __future__ import annotations

from typing import Any

from ecu.diagnostics.dtc import DtcMemory, DtcSpec, dtc_code, dtc_text, status_words
from ecu.diagnostics.monitors import DTC_SPECS
from ecu.diagnostics.server import DiagTiming, Nrc, UdsServer
from ecu.diagnostics.services import security_key


def attach_diagnostics(node: Any, **kwargs: Any) -> UdsServer:
    """Give an ECU node (:class:`~ecu.node.EcuNode`) its UDS server; keyword arguments go to it."""
    return UdsServer(node, **kwargs)


__all__ = ["DTC_SPECS", "DiagTiming", "DtcMemory", "DtcSpec", "Nrc", "UdsServer", "attach_diagnostics",
           "dtc_code", "dtc_text", "security_key", "status_words"]
