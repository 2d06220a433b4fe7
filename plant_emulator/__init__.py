"""Plant emulator: the paper's three plants as bus nodes (DBC node ``PLANT``).

* :mod:`plant_emulator.etc` - electronic throttle body, Section 4 (57-62),
  Karnopp stick-slip friction and the limp-home preload, exact integration;
* :mod:`plant_emulator.traction` - vehicle, driveline, engine and Burckhardt
  tires, Section 3 (48), and the scenario author's helpers
  (:func:`tire_force_max`, :func:`peak_hold_authority`,
  :func:`holding_multiplier`, :func:`peak_hold_throttle_range`);
* :mod:`plant_emulator.pneumatic` - pneumatic throttle actuator, Section 5;
* :mod:`plant_emulator.sensors` - sensor noise and the redundant TPS pair;
* :mod:`plant_emulator.node` - the plant nodes.

Never imported by ``ecu``: the ECU knows the plant only through the bus.
The hot modules are compiled with the bench core (``setup.py``); ``canhil``
is imported first so that :mod:`canhil._native` decides between the compiled
and the source modules before any of them loads.
"""

import canhil  # noqa: F401  (first: compiled or source modules, see canhil._native)
from plant_emulator._common import parameter_table, with_overrides
from plant_emulator.etc import ElectronicThrottle, EtcParams
from plant_emulator.node import (
    PLANTS,
    EtcPlantNode,
    HeldCommand,
    PlantNode,
    PtaPlantNode,
    TractionPlantNode,
)
from plant_emulator.pneumatic import HOLD, VACUUM, VENT, PneumaticActuator, PtaParams
from plant_emulator.sensors import NoiseSource, ThrottlePositionPair, Tps2Characteristic
from plant_emulator.traction import (
    SURFACES,
    TIRE_CURVES,
    EngineTorqueMap,
    PeakHoldAuthority,
    SurfaceSchedule,
    TireCurve,
    TractionParams,
    TractionVehicle,
    holding_multiplier,
    peak_hold_authority,
    peak_hold_throttle_range,
    tire_force_max,
)

__all__ = [
    "HOLD", "PLANTS", "SURFACES", "TIRE_CURVES", "VACUUM", "VENT", "ElectronicThrottle",
    "EngineTorqueMap", "EtcParams", "EtcPlantNode", "HeldCommand", "NoiseSource",
    "PeakHoldAuthority", "PlantNode", "PneumaticActuator", "PtaParams", "PtaPlantNode",
    "SurfaceSchedule", "ThrottlePositionPair", "TireCurve", "Tps2Characteristic",
    "TractionParams", "TractionPlantNode", "TractionVehicle", "holding_multiplier",
    "parameter_table", "peak_hold_authority", "peak_hold_throttle_range", "tire_force_max",
    "with_overrides",
]
