"""Which verdicts of canhil's scenarios need the frames a device under test may not send.

``canhil run --realtime --dut ecu|plant`` reports these as *not judged* when the DUT does not send
the message (:func:`canhil.dut.judge.split_not_judged`). The table is checked by
``tests/test_dut.py``: judging a log with one optional message removed changes exactly the verdicts
listed for it (on the scenarios it runs).
"""

from __future__ import annotations

from canhil.dut.judge import register_needs

NEEDS: dict[str, tuple[str, ...]] = {}
NEEDS.update({
    # ECU_Estimates: the estimators' outputs
    "plate-speed estimate error (RMS / RMS speed)": ("ECU_Estimates", "Plant_TruthThrottle"),
    "throttle-rate estimate error (RMS / RMS rate)": ("ECU_Estimates", "Plant_TruthThrottle"),
    "force estimate error (RMS / TireForceMax)": ("ECU_Estimates", "Plant_Truth"),
    # ECU_Status: mode and fault flags
    "burst: FALLBACK + FaultCrc reported": ("ECU_Status",),
    "drop: FALLBACK + FaultTimeout reported": ("ECU_Status",),
    "frozen: FALLBACK + FaultCounter reported": ("ECU_Status",),
    "FALLBACK + FaultCrc reported": ("ECU_Status",),
    "FALLBACK + FaultTimeout reported": ("ECU_Status",),
    "FALLBACK reported outside the fault windows": ("ECU_Status",),
    "FALLBACK reported outside the fault window": ("ECU_Status",),
    "ECU FALLBACK + FaultTimeout after the plant's last frame": ("ECU_Status",),
    "ECU_Status FALLBACK frames outside the plant's absence": ("ECU_Status",),
    # Plant_TruthThrottle: the plate without sensor noise (a plant under test may not send it)
    "steady error (worst step)": ("Plant_TruthThrottle",),
    "ripple at the held angle (worst step)": ("Plant_TruthThrottle",),
    "limp-home crossings by the plate": ("Plant_TruthThrottle",),
    "tracking error RMS": ("Plant_TruthThrottle",),
    "tracking error max": ("Plant_TruthThrottle",),
    "settle time +-0.1 deg (worst step, truth)": ("Plant_TruthThrottle",),
    "steps the plate did not follow": ("Plant_TruthThrottle",),
})
register_needs(NEEDS)
