"""C firmware in virtual time: a DUT's logic, compiled as a shared library, as a bench node.

A foreign ECU written in C (``examples/c_ecu/pta_ecu.c``) keeps its inputs' checks, its law and its
command frame in functions that do no I/O; its ``main`` drives them from a raw SocketCAN socket and the
monotonic clock. Built with ``-DCANHIL_CORE -shared -fPIC``, the same source exports four functions
instead of ``main``, and :class:`SharedLibraryNode` runs them on canhil's virtual time, frame for frame
with the bench's plant and tester, deterministic, on a host without SocketCAN:

``void core_init(void)``
    reset every state (called when the node is built);
``void core_receive(double t, uint32_t can_id, const uint8_t *data, int dlc)``
    a frame received at firmware time ``t`` (s);
``uint32_t core_period(double t, uint8_t data[8])``
    one period at time ``t``: fills the 8 data bytes of the frame to send (its own counter and CRC)
    and returns its CAN id;
``double core_period_s(void)``
    the period (s).

The same bytes then go on a real bus from the program's own ``main`` (``canhil run --realtime --dut
ecu``). A library keeps its state in static variables: one node per library file at a time.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

from canhil.codec import Network
from canhil.errors import UserError
from canhil.node import Frame, Node

ABI = ("core_init", "core_receive", "core_period", "core_period_s")
"""The functions a firmware library exports (see the module docstring)."""


class SharedLibraryNode(Node):
    """The firmware of ``library`` (see the module docstring) as the node ``name``.

    Parameters
    ----------
    network
        The DBC network (names the node's frames in the log).
    name
        The DBC node it replaces (``"ECU"`` for ``--dut ecu``).
    library
        The shared library built with ``-DCANHIL_CORE -shared -fPIC``.
    phase_s
        When in each period the firmware runs (canhil's own ECU runs 0.5 ms after the plant's sensor frame
        is due; a real one runs at any phase).
    """

    def __init__(self, network: Network, name: str, library: Path | str, *, phase_s: float = 0.0005) -> None:
        path = Path(library)
        try:
            lib = ctypes.CDLL(str(path.resolve()))
        except OSError as exc:
            raise UserError(f"{path}: cannot load the firmware library: {exc}") from exc
        missing = [f for f in ABI if not hasattr(lib, f)]
        if missing:
            raise UserError(f"{path}: the firmware library does not export {', '.join(missing)} "
                            f"(build it with -DCANHIL_CORE -shared -fPIC; canhil.dut.native lists the functions)")
        lib.core_init.argtypes, lib.core_init.restype = [], None
        lib.core_receive.argtypes = [ctypes.c_double, ctypes.c_uint32, ctypes.c_char_p, ctypes.c_int]
        lib.core_receive.restype = None
        lib.core_period.argtypes, lib.core_period.restype = [ctypes.c_double, ctypes.c_char_p], ctypes.c_uint32
        lib.core_period_s.argtypes, lib.core_period_s.restype = [], ctypes.c_double
        period = float(lib.core_period_s())
        if not 0.0 < period <= 10.0:
            raise UserError(f"{path}: core_period_s() returned {period} s (not a period)")
        super().__init__(network, name)
        self.library = path
        self.period_s = period
        self._lib = lib
        self._buffer = ctypes.create_string_buffer(8)
        lib.core_init()
        self.on_any(self._receive)
        self.every(period, self._tick, phase_s=phase_s, name="firmware")

    def _receive(self, t_ns: int, frame: Frame) -> None:
        if frame.is_error or frame.is_remote or frame.sender == self.name:
            return
        self._lib.core_receive(t_ns * 1e-9, frame.arbitration_id, frame.data, len(frame.data))

    def _tick(self, t_ns: int) -> None:
        can_id = int(self._lib.core_period(t_ns * 1e-9, self._buffer))
        self.send_frame(Frame(can_id & 0x7FF, self._buffer.raw, sender=self.name))
