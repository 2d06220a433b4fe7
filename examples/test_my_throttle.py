"""A HIL test of the electronic throttle, written with canhil's ``hil`` fixture (docs/writing-tests.md).

Copy this file next to your own tests: ``python -m pytest test_my_throttle.py`` runs it in virtual
time; ``python -m pytest test_my_throttle.py --canhil-clock real --canhil-interface udp_multicast``
runs it unchanged in real time, the plant and the ECU as processes on the bus.
"""

from __future__ import annotations

import numpy as np

SETPOINT = "Driver_Cmd.ThrottleSetpoint"
PLATE = "Plant_TruthThrottle.PlateAngle"
SENSOR = "ETC_Sensor.ThrottlePosition"


def test_step_settles_and_holds(hil):
    """A step from limp-home to 40 deg reaches the band within 150 ms and holds it +-0.5 deg."""
    bench = hil.bench("etc")
    bench.run(0.1)
    step = bench.set(SETPOINT, 40.0)
    reached = bench.wait_until(SENSOR, within=(40.0, 1.0), timeout=0.15)
    bench.run(0.4)

    bench.expect(PLATE, within=(40.0, 0.5), after=0.15, for_s=0.3, since=step)
    bench.expect("ECU_Status.Mode", equals="CLOSED_LOOP", since=step, name="ECU in closed loop")
    assert reached.t - step.t < 0.15


def test_ramp_is_tracked(hil):
    """A 100 deg/s ramp 15 -> 45 deg: the true plate follows within 3 deg, and ends within 0.5 deg."""
    bench = hil.bench("etc")
    bench.set(SETPOINT, 15.0)
    bench.run(0.3)
    start = bench.ramp(SETPOINT, 15.0, 45.0, 0.3)
    bench.run(0.6)

    t, plate = bench.signal(PLATE)
    t_cmd, cmd = bench.signal(SETPOINT)
    during = (t >= start.t + 0.03) & (t <= start.t + 0.3)
    error = np.abs(plate[during] - np.interp(t[during], t_cmd, cmd))
    bench.check("ramp tracking error (max)", float(np.max(error)), "<=", 3.0, "deg")
    bench.expect(PLATE, within=(45.0, 0.5), after=0.45, since=start)


def test_sensor_dropout_falls_back(hil):
    """With ETC_Sensor gone for 50 ms the ECU falls back within 3 cycles and a status frame, and
    returns to closed loop once the sensor is back; the plate is then at the setpoint again."""
    bench = hil.bench("etc")
    bench.set(SETPOINT, 30.0)
    bench.run(0.3)
    bench.fault("drop", id="ETC_Sensor", duration=0.05)
    fallback = bench.wait_until("ECU_Status.Mode", equals="FALLBACK", timeout=0.04)
    back = bench.wait_until("ECU_Status.Mode", equals="CLOSED_LOOP", timeout=0.2)
    bench.run(0.3)

    assert not fallback.timed_out and not back.timed_out
    bench.expect(PLATE, within=(30.0, 1.0), after=0.15, for_s=0.1, since=back)
