"""Every scenario canhil ships; importing this module registers them."""

from hil_tests import bus_timing, etc_scenarios  # noqa: F401
