"""Every scenario canhil ships; importing this module registers them.

It is the ``canhil.scenarios`` entry point of this package (``pyproject.toml``); :data:`MODULES` fixes the
order in which :func:`canhil.runner.scenario.load_scenarios` lists them.
"""

from hil_tests import (
    bus_timing,
    diag_scenarios,
    dut_needs,  # noqa: F401  (registers which verdicts need the frames a DUT may not send)
    etc_scenarios,
    fault_scenarios,
    pta_scenarios,
    traction_scenarios,
)

MODULES = (bus_timing, etc_scenarios, diag_scenarios, pta_scenarios, fault_scenarios, traction_scenarios)
"""The scenario modules, in the order the scenarios are listed and run."""
