"""Open-loop responses of the three plants (README plots) and their cost per simulated second.

Usage::

    .venv/bin/python bench/plots_plants.py            # plots to docs/img/, then the cost table
    .venv/bin/python bench/plots_plants.py --no-plots # only the cost table

The cost is measured in virtual time with a minimal command sender on the bus
(the ETC at its 1 ms cycle, the others at 10 ms): the loop runs once while the
plant node's inputs (frames, transmit instants) are recorded, then a fresh
plant node replays them alone (best of five), which times the plant node's own
work - E2E check and decode of its commands, zero-order hold, model advance,
sensor sampling and noise - without the encoder and the bus. The loop's total
(codec, bus, sender) is shown too.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from canhil.codec import Network  # noqa: E402
from canhil.node import Frame, Node  # noqa: E402
from canhil.virtual import VirtualRuntime  # noqa: E402
from plant_emulator import (  # noqa: E402
    HOLD,
    VACUUM,
    VENT,
    ElectronicThrottle,
    EtcPlantNode,
    PneumaticActuator,
    PtaPlantNode,
    SurfaceSchedule,
    TractionParams,
    TractionPlantNode,
    TractionVehicle,
    tire_force_max,
)

IMG = Path(__file__).resolve().parents[1] / "docs" / "img"
MS = 1_000_000


# -- open-loop plots ------------------------------------------------------------

def plot_etc(path: Path) -> None:
    plant = ElectronicThrottle()
    steps = [(0.0, 12.0), (0.25, 0.0), (1.6, 2.9), (4.0, 2.75), (5.0, -12.0), (5.3, 0.0)]
    t_end = 6.0
    rows = []
    k = 0
    t_ns = 0
    while t_ns <= t_end * 1e9:
        while k < len(steps) and steps[k][0] * 1e9 <= t_ns:
            plant.set_voltage(steps[k][1])
            k += 1
        plant.advance_to(t_ns)
        rows.append((t_ns * 1e-9, plant.voltage, *plant.sample()))
        t_ns += MS // 2
    t, u, angle, speed, current = (list(c) for c in zip(*rows, strict=True))
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    axes[0].plot(t, angle)
    axes[0].axhline(11.0, color="grey", lw=0.6, ls="--")
    axes[0].set_ylabel("plate angle (deg)")
    axes[0].set_title("Electronic throttle, open loop: 12 V step, 0 V, 2.9 V, 2.75 V, -12 V, 0 V")
    axes[1].plot(t, current, color="C1")
    axes[1].set_ylabel("motor current (A)")
    axes[2].step(t, u, where="post", color="C2")
    axes[2].set_ylabel("voltage (V)")
    axes[2].set_xlabel("time (s)")
    inset = axes[0].inset_axes((0.52, 0.5, 0.2, 0.42))
    n = int(0.15 / 0.0005)
    inset.plot([x * 1e3 for x in t[:n]], angle[:n])
    inset.set_title("step: 11 -> 85 deg", fontsize=7)
    inset.set_xlabel("ms", fontsize=7)
    inset.tick_params(labelsize=6)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_pta(path: Path) -> None:
    plant = PneumaticActuator()
    steps = [(0.0, VACUUM), (0.8, HOLD), (1.6, VENT), (2.0, VACUUM), (2.2, HOLD), (3.2, VENT)]
    rows = []
    k = 0
    t_ns = 0
    while t_ns <= 4.0e9:
        while k < len(steps) and steps[k][0] * 1e9 <= t_ns:
            plant.set_valve(steps[k][1])
            k += 1
        plant.advance_to(t_ns)
        rows.append((t_ns * 1e-9, plant.valve, plant.angle_deg, plant.rate_deg_s))
        t_ns += MS
    t, valve, angle, rate = (list(c) for c in zip(*rows, strict=True))
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    axes[0].plot(t, angle)
    axes[0].set_ylabel("throttle angle (deg)")
    axes[0].set_title("Pneumatic actuator, open loop: VACUUM, HOLD, VENT, VACUUM, HOLD, VENT")
    axes[1].plot(t, rate, color="C1")
    axes[1].set_ylabel("rate (deg/s)")
    axes[2].step(t, valve, where="post", color="C2")
    axes[2].set_yticks([HOLD, VACUUM, VENT], ["HOLD", "VACUUM", "VENT"])
    axes[2].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_traction(path: Path) -> None:
    p = TractionParams()
    schedule = SurfaceSchedule.parse("DRY,ICE@1.5,SNOW@3,DRY@4.5")
    plant = TractionVehicle(p, schedule)
    plant.set_pedal(25.0)
    rows = []
    t_ns = 0
    while t_ns <= 6.0e9:
        plant.advance_to(t_ns)
        rows.append((t_ns * 1e-9, plant.vehicle_speed_m_s * 3.6,
                     p.wheel_radius_m * plant.wheel_speed_rad_s * 3.6, plant.slip,
                     plant.tire_force_n, plant.tire_force_max_n, plant.engine_speed_rpm))
        t_ns += 5 * MS
    t, v, rw, slip, force, fmax, rpm = (list(c) for c in zip(*rows, strict=True))
    fig, axes = plt.subplots(4, 1, figsize=(8, 8.5), sharex=True)
    axes[0].plot(t, v, label="vehicle (undriven wheel)")
    axes[0].plot(t, rw, label="driven wheel")
    axes[0].set_ylabel("speed (km/h)")
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"Traction, open loop: pedal 25 % ({p.throttle_from_pedal(25):.1f} deg), "
                      "u = 1; DRY, ICE @1.5 s, SNOW @3 s, DRY @4.5 s", fontsize=10)
    axes[1].plot(t, slip, color="C2")
    axes[1].set_ylabel("slip")
    axes[2].plot(t, force, label="tire force")
    axes[2].plot(t, fmax, "--", label="TireForceMax")
    axes[2].set_ylabel("force (N)")
    axes[2].legend(fontsize=8)
    axes[3].plot(t, rpm, color="C3")
    axes[3].set_ylabel("engine (rpm)")
    axes[3].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- cost per simulated second --------------------------------------------------

class Sender(Node):
    """Sends one command message at its DBC cycle (values from ``values(t_ns)``)."""

    def __init__(self, network: Network, name: str, message: str,
                 values: Callable[[int], dict[str, Any]], listen: tuple[str, ...] = ()) -> None:
        super().__init__(network, name)
        for m in listen:
            self.on(m)
        self.transmit(message, values, phase_s=0.0004)


PRODUCERS = {"ETC_Sensor": "_sensor", "PTA_Sensor": "_sensor", "Plant_TruthThrottle": "_truth",
             "Engine_Status": "_engine", "Wheel_Speeds": "_wheels", "Plant_Truth": "_truth"}
"""The plant nodes' producer method of each message they send."""

Event = tuple[int, Frame | None, str | None]


def record(nodes: list[Node], seconds: float) -> tuple[list[Event], float]:
    """Run the loop once; the plant's (``nodes[0]``) inputs in order, and the loop's ms/sim-s."""
    plant = nodes[0]
    trace: list[Event] = []
    deliver = plant.deliver

    def recorded_deliver(t_ns: int, frame: Frame) -> None:
        trace.append((t_ns, frame, None))
        deliver(t_ns, frame)

    plant.deliver = recorded_deliver  # type: ignore[method-assign]
    for task in plant.tasks:
        def recorded_run(t_ns: int, run: Callable[[int], None] = task.run,
                         message: str = task.name.split(":", 1)[1]) -> None:
            trace.append((t_ns, None, message))
            run(t_ns)
        task.run = recorded_run
    rt = VirtualRuntime(nodes)
    t0 = time.perf_counter()
    rt.run(seconds)
    return trace, (time.perf_counter() - t0) / seconds * 1e3


def replay_ms(make_plant: Callable[[], Node], trace: list[Event], seconds: float,
              repeats: int = 5) -> float:
    """Best of ``repeats``: ms per simulated second of the plant node's own work.

    A fresh plant node gets the recorded frames (``deliver``: E2E check, decode,
    command handlers, model advance) and the recorded transmit instants (its
    producers: advance, sampling, noise); encoding and the bus are left out.
    """
    best = math.inf
    for _ in range(repeats):
        plant = make_plant()
        producers = {m: getattr(plant, name) for m, name in PRODUCERS.items() if hasattr(plant, name)}
        deliver = plant.deliver
        t0 = time.perf_counter()
        for t_ns, frame, message in trace:
            if frame is not None:
                deliver(t_ns, frame)
            else:
                plant.now_ns = t_ns
                producers[message](t_ns)  # type: ignore[index]
        best = min(best, time.perf_counter() - t0)
    return best / seconds * 1e3


def measure(seconds: float = 5.0) -> list[tuple[str, float, float]]:
    """Per plant: (name, plant ms per simulated second, whole loop ms per simulated second)."""
    network = Network()

    def etc_sender() -> Node:
        # a crude bang-bang position loop at 1 ms: the plate keeps moving, sticking, reversing
        ecu = Sender(network, "ECU", "ETC_Cmd", lambda t: {
            "MotorVoltage": 12.0 if ecu.latest("ETC_Sensor").get("ThrottlePosition", 0.0)
            < 40 + 25 * math.sin(2 * math.pi * t * 1e-9) else -4.0}, listen=("ETC_Sensor",))
        return ecu

    def pta_sender() -> Node:
        return Sender(network, "ECU", "PTA_ValveCmd",
                      lambda t: {"Valve": ("VACUUM", "HOLD", "VENT")[int(t * 1e-9 * 4) % 3]})

    def traction_senders() -> list[Node]:
        spark = Sender(network, "ECU", "Spark_Cmd", lambda t: {
            "SparkTorqueMultiplier": 0.6 + 0.4 * (0.5 + 0.5 * math.sin(t * 1e-8))})
        driver = Sender(network, "TESTER", "Driver_Cmd",
                        lambda t: {"ThrottleSetpoint": 0.0, "PedalPosition": 30.0})
        return [spark, driver]

    def traction() -> Node:
        return TractionPlantNode(network, schedule=SurfaceSchedule.parse("WET,ICE@1,DRY@3"))

    cases: list[tuple[str, Callable[[], Node], Callable[[], list[Node]]]] = [
        ("etc (1 ms)", lambda: EtcPlantNode(network), lambda: [etc_sender()]),
        ("pta (10 ms)", lambda: PtaPlantNode(network), lambda: [pta_sender()]),
        ("traction (10 ms)", traction, traction_senders),
    ]
    out = []
    for name, make_plant, others in cases:
        trace, loop = record([make_plant(), *others()], seconds)
        out.append((name, replay_ms(make_plant, trace, seconds), loop))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-plots", action="store_true")
    parser.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per plant")
    args = parser.parse_args()
    if not args.no_plots:
        IMG.mkdir(parents=True, exist_ok=True)
        plot_etc(IMG / "plant_etc.png")
        plot_pta(IMG / "plant_pta.png")
        plot_traction(IMG / "plant_traction.png")
        print(f"plots in {IMG}")
    print(f"{'plant':18} {'plant ms/sim-s':>15} {'loop ms/sim-s':>14} {'loop speed-up':>14}")
    for name, plant_ms, loop_ms in measure(args.seconds):
        print(f"{name:18} {plant_ms:15.2f} {loop_ms:14.2f} {1000 / loop_ms:13.0f}x")
    print(f"(peak tire forces: {', '.join(f'{s} {tire_force_max(s):.0f} N' for s in ('DRY', 'ICE'))})")


if __name__ == "__main__":
    main()
