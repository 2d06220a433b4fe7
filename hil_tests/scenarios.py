"""Every scenario canhil ships; importing this module registers them."""

from hil_tests import bus_timing  # noqa: F401
