"""canhil's own loops for the test vocabulary (:mod:`canhil.testing`): the electronic throttle
(:data:`hil_tests.etc_scenarios.ETC_LOOP`) and the pneumatic throttle actuator
(:data:`hil_tests.pta_scenarios.PTA_LOOP`), plant and ECU as the scenarios build them.

This module is the ``canhil.loops`` entry point of this package (``pyproject.toml``).
"""

from canhil.testing.loops import register_loop
from hil_tests import etc_scenarios, pta_scenarios

ETC = register_loop(etc_scenarios.ETC_LOOP)
PTA = register_loop(pta_scenarios.PTA_LOOP)
