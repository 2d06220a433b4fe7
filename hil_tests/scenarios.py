"""Every scenario canhil ships; importing this module registers them."""

from hil_tests import bus_timing, etc_scenarios, fault_scenarios, pta_scenarios, traction_scenarios  # noqa: F401
