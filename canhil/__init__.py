"""canhil: a hardware-in-the-loop style CAN bus emulator.

The bench (this package) holds the node API (:mod:`canhil.node`), the DBC
codec with E2E protection (:mod:`canhil.codec`, :mod:`canhil.e2e`), exact
frame lengths (:mod:`canhil.frames`), the virtual-time runtime and its
simulated bus (:mod:`canhil.virtual`, :mod:`canhil.simbus`,
:mod:`canhil.faults`), the real-time runtime on python-can buses
(:mod:`canhil.realtime`, :mod:`canhil.buses`), logs (:mod:`canhil.buslog`)
and the command line (:mod:`canhil.cli`). The hot modules may be compiled
with mypyc (:mod:`canhil._native` says whether they are in use).
"""

from canhil import _native

__version__ = "0.1.0"
NATIVE = _native.STATUS
