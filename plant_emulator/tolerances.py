"""How far a real vehicle may be from the nominal model: one tolerance box per plant.

The ECU is calibrated on the nominal parameters (``ecu.nominal``); a vehicle
on the road is somewhere inside these boxes and the ECU is never told where.
Each dimension states its physical cause. The boxes are the acceptance box of
issue #13; :data:`DEFAULT_VEHICLES` are the stated off-nominal vehicles that
the default run of every control scenario uses (``canhil run`` judges a
vehicle, not a copy of the model). Hardware the ECU may know exactly (the
gear ratio, the multiplier floor u_min) is not spread.
"""

from __future__ import annotations

from canhil.campaign.box import Dimension, ToleranceBox

ETC_BOX = ToleranceBox("etc", (
    Dimension("plate_inertia", 0.8, 1.2, "unit-to-unit spread of plate, shaft and gear train; deposits on the plate",
              ("plate_inertia_kg_m2",)),
    Dimension("viscous_friction", 0.5, 1.5, "grease viscosity with temperature (-30 to +120 C) and wear",
              ("viscous_friction_nm_s_per_rad",)),
    Dimension("torque_constant", 0.9, 1.1, "magnet strength: unit-to-unit spread and temperature",
              ("torque_constant_nm_per_a",)),
    Dimension("armature_resistance", 0.9, 1.3, "copper temperature (-20 to +100 C: -10 % to +30 %)",
              ("armature_resistance_ohm",)),
    Dimension("spring_stiffness", 0.85, 1.15, "return-spring spread and fatigue", ("spring_stiffness_nm_per_rad",)),
    Dimension("spring_preload", 0.8, 1.2, "limp-home preload spread and relaxation", ("spring_preload_nm",)),
    Dimension("coulomb_friction", 0.5, 2.0, "bearing and gear wear, coking, cold grease",
              ("coulomb_friction_nm", "static_friction_nm")),
    Dimension("static_to_coulomb", 1.0, 1.3, "breakaway (static) friction above sliding friction",
              ("static_friction_nm", "coulomb_friction_nm"), kind="ratio"),
    Dimension("position_noise", 1.0, 2.0, "sensor track wear, supply ripple, EMC",
              ("tps_noise_deg", "tps2_noise_v")),
    Dimension("setpoint_ramp", 130.0, 300.0, "driver and cruise-control pedal rates, deg/s of setpoint "
              "(stimulus of etc_tracking)", ("ramp_rate_deg_s",), kind="value", nominal=130.0, target="scenario"),
), known=("gear_ratio", "supply_voltage_v", "limp_home_angle_deg"))

PTA_BOX = ToleranceBox("pta", (
    Dimension("vacuum_frequency", 0.85, 1.15, "manifold vacuum level, diaphragm and spring spread",
              ("vacuum_natural_freq_rad_s",)),
    Dimension("vacuum_damping", 0.85, 1.15, "diaphragm friction with temperature and age", ("vacuum_damping_ratio",)),
    Dimension("vent_frequency", 0.85, 1.15, "vent orifice spread, return-spring spread", ("vent_natural_freq_rad_s",)),
    Dimension("vent_damping", 0.85, 1.15, "diaphragm friction with temperature and age", ("vent_damping_ratio",)),
    Dimension("hold_leak", 0.0, 3.0, "valve seat and hose leaks: none (new) to three times nominal (aged)",
              ("hold_leak_rate_per_s",)),
    Dimension("position_noise", 1.0, 2.0, "sensor wear and EMC", ("position_noise_deg",)),
), known=("lower_stop_deg", "upper_stop_deg"))

TRACTION_BOX = ToleranceBox("traction", (
    Dimension("vehicle_mass", 1.0, 1.25, "passengers and luggage (the normal load on the driven axle with it)",
              ("vehicle_mass_kg", "normal_load_n")),
    Dimension("wheel_radius", 0.97, 1.03, "tyre wear, pressure, other tyre sizes", ("wheel_radius_m",)),
    Dimension("wheel_inertia", 0.8, 1.2, "wheel and tyre sizes, steel or alloy rims", ("wheel_inertia_kg_m2",)),
    Dimension("engine_inertia", 0.85, 1.15, "flywheel and accessory spread", ("engine_inertia_kg_m2",)),
    Dimension("shaft_stiffness", 0.7, 1.3, "drive-shaft and mount spread, rubber with temperature",
              ("shaft_stiffness_nm_per_rad",)),
    Dimension("shaft_damping", 0.5, 1.5, "rubber mounts with temperature and age", ("shaft_damping_nm_s_per_rad",)),
    Dimension("drag", 0.7, 1.3, "roof box, open windows, headwind", ("drag_coefficient_kg_m",)),
    Dimension("engine_torque", 0.9, 1.1, "engine spread, fuel quality, air temperature and altitude "
              "(around the scenario's torque scale)", ("engine_torque_scale",)),
), known=("gear_ratio", "spark_multiplier_min"))

BOXES: dict[str, ToleranceBox] = {"etc": ETC_BOX, "pta": PTA_BOX, "traction": TRACTION_BOX}

DEFAULT_VEHICLES: dict[str, dict[str, float]] = {
    # a throttle body at mid-life on a warm engine: worn and sticky, hot copper, noisier sensor
    "etc": {"plate_inertia": 1.1, "viscous_friction": 1.3, "torque_constant": 0.95, "armature_resistance": 1.15,
            "spring_stiffness": 0.9, "spring_preload": 1.1, "coulomb_friction": 1.4, "static_to_coulomb": 1.15,
            "position_noise": 1.5},
    # an aged pneumatic actuator: slower vacuum side, a leaking hold, a noisier sensor
    "pta": {"vacuum_frequency": 0.92, "vacuum_damping": 1.08, "vent_frequency": 1.07, "vent_damping": 0.9,
            "hold_leak": 2.0, "position_noise": 1.5},
    # a loaded car on worn tyres with a softer drive line and a slightly strong engine
    "traction": {"vehicle_mass": 1.12, "wheel_radius": 0.985, "wheel_inertia": 1.1, "engine_inertia": 0.92,
                 "shaft_stiffness": 0.8, "shaft_damping": 1.3, "drag": 1.15, "engine_torque": 1.06},
}
"""The stated off-nominal vehicle each control scenario runs on by default."""

for _loop, _vehicle in DEFAULT_VEHICLES.items():
    BOXES[_loop].check(_vehicle, inside=True)
