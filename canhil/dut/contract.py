"""The DUT contract, from the DBC: what an ECU or a plant under test must receive and send on a loop.

A loop (``etc``, ``pta``, ``traction``) is a set of DBC messages: the commands the ECU sends the
plant, the sensors the plant sends the ECU, the tester's stimulus ``Driver_Cmd`` and the frames for
the tester only (``ECU_Status``, ``ECU_Estimates``, ``ECU_Debug`` from the ECU; the truth frames
from the plant). A DUT **must** send its loop's commands (ECU) or sensors (plant) at their DBC
cycle with the E2E profile; the tester-only frames are optional: verdicts that need them are
reported as *not judged* when the DUT does not send them. Cycle times, E2E data ids, signal
layouts and safe states (the message comments, ``Safe state on loss: ...``) come from the DBC as
loaded by :class:`canhil.codec.Network`; the receiver rules (3-cycle timeout, 2 good frames to
recover) are the DBC's network comment and :class:`canhil.codec.RxMonitor`'s.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from canhil.codec import Network
from canhil.e2e import e2e_crc
from canhil.errors import UserError

DUT_ROLES = ("ecu", "plant")
"""``--dut`` values: the DBC node the device under test takes the place of (``ECU`` or ``PLANT``)."""

TIMEOUT_CYCLES = 3
"""A receiver declares a message timed out 3 cycle times after its last good frame (DBC network comment)."""
RECOVERY_FRAMES = 2
"""Good frames a receiver needs after a bad frame or a timeout before it uses the message again
(:class:`canhil.codec.RxMonitor`'s default ``recovery_frames``, checked by ``tests/test_dut.py``)."""


@dataclass(frozen=True)
class Loop:
    """The DBC messages of one control loop."""

    name: str
    commands: tuple[str, ...]
    """ECU -> PLANT actuator commands (each with a safe value on loss)."""
    sensors: tuple[str, ...]
    """PLANT -> ECU measurements."""
    ecu_tester: tuple[str, ...]
    """ECU -> TESTER (optional for an ECU under test)."""
    plant_tester: tuple[str, ...]
    """PLANT -> TESTER truth (optional for a plant under test)."""
    plant_stimulus: bool = False
    """Whether the plant reads ``Driver_Cmd`` (the traction vehicle's pedal)."""
    recovery_shows: bool = True
    """Whether an ECU's recovery shows in its commands: holding a throttle away from limp-home needs a
    non-safe command (0 V / VENT would let it go); a traction controller at full grip commands the safe
    multiplier 1 anyway."""


LOOPS: dict[str, Loop] = {
    "etc": Loop("etc", ("ETC_Cmd",), ("ETC_Sensor",), ("ECU_Status", "ECU_Estimates", "ECU_Debug"),
                ("Plant_TruthThrottle",)),
    "pta": Loop("pta", ("PTA_ValveCmd",), ("PTA_Sensor",), ("ECU_Status", "ECU_Estimates", "ECU_Debug"),
                ("Plant_TruthThrottle",)),
    "traction": Loop("traction", ("Spark_Cmd",), ("Engine_Status", "Wheel_Speeds"),
                     ("ECU_Status", "ECU_Estimates", "ECU_Debug"), ("Plant_Truth",), plant_stimulus=True,
                     recovery_shows=False),
}
"""canhil's loops (``tests/test_dut.py`` checks them against the bench's own nodes)."""

STIMULUS = "Driver_Cmd"

SAFE_VALUES: dict[str, tuple[str, float, str]] = {
    "ETC_Cmd": ("MotorVoltage", 0.0, "0 V"),
    "PTA_ValveCmd": ("Valve", 2.0, "VENT"),
    "Spark_Cmd": ("SparkTorqueMultiplier", 1.0, "1"),
}
"""Command message -> (signal, safe value, the DBC comment's words): what the ECU sends when its
inputs are invalid and what the plant applies when the command is lost (``tests/test_dut.py`` checks
the words against the DBC's ``Safe state on loss: ...`` comments)."""

SAFE_STATE_SIGNAL = ("Plant_TruthThrottle", "SafeState")
"""The plant's own report that it holds a safe value (optional truth frame of the throttle loops)."""


@dataclass(frozen=True)
class Contract:
    """What a DUT of ``role`` must do on ``loop``."""

    role: str
    loop: Loop
    must_send: tuple[str, ...]
    may_send: tuple[str, ...]
    receives: tuple[str, ...]

    @property
    def node(self) -> str:
        """The DBC node name the DUT takes the place of."""
        return self.role.upper()

    @property
    def bench_roles(self) -> tuple[str, ...]:
        """The roles the bench still runs (the other side and the tester)."""
        return tuple(r for r in ("PLANT", "ECU", "TESTER") if r != self.node)


def contract_of(role: str, loop: str) -> Contract:
    """The contract of a DUT in ``role`` (``ecu`` / ``plant``) on ``loop``."""
    if role not in DUT_ROLES:
        raise UserError(f"--dut {role!r}: expected one of {', '.join(DUT_ROLES)}")
    if loop not in LOOPS:
        raise UserError(f"--loop {loop!r}: expected one of {', '.join(LOOPS)}")
    lp = LOOPS[loop]
    if role == "ecu":
        return Contract(role, lp, lp.commands, lp.ecu_tester, (*lp.sensors, STIMULUS))
    return Contract(role, lp, lp.sensors, lp.plant_tester, (*lp.commands, *((STIMULUS,) if lp.plant_stimulus else ())))


def loop_of_messages(messages: set[str]) -> str:
    """The loop whose sensor messages are all among ``messages`` (what a scenario's nodes transmit)."""
    found = [name for name, lp in LOOPS.items() if set(lp.sensors) <= messages]
    if len(found) != 1:
        raise UserError(f"cannot tell the loop of the messages {', '.join(sorted(messages)) or 'none'}: "
                        f"--dut needs a scenario of one of the loops {', '.join(LOOPS)}")
    return found[0]


def timeout_s(network: Network, message: str) -> float:
    """The receiver's timeout of ``message``: :data:`TIMEOUT_CYCLES` of its DBC cycle."""
    return TIMEOUT_CYCLES * cycle_s(network, message)


def cycle_s(network: Network, message: str) -> float:
    ns = network[message].cycle_time_ns
    if ns is None:
        raise UserError(f"{network.path.name}: message {message} has no GenMsgCycleTime")
    return ns * 1e-9


def _comment(network: Network, message: str) -> str:
    comment = network.db.get_message_by_name(message).comment
    return str(comment) if comment else ""


def safe_state_words(network: Network, message: str) -> str | None:
    """The words after ``Safe state on loss:`` in the message's DBC comment."""
    m = re.search(r"Safe state on loss:\s*([^.]+(?:\.\d+)?)", _comment(network, message))
    return m.group(1).strip() if m else None


def _signals(network: Network, message: str, receiver: str | None = None) -> str:
    out = []
    for s in network.db.get_message_by_name(message).signals:
        if s.name in ("CRC", "Counter"):
            continue
        if receiver is not None and receiver not in s.receivers:
            continue
        unit = f" {s.unit}" if s.unit else ""
        kind = f"{'s' if s.is_signed else 'u'}{s.length}"
        out.append(f"{s.name} (bit {s.start}, {kind}, x{s.scale:g}{unit})")
    return ", ".join(out)


def worked_example(network: Network, message: str, values: dict[str, float | str], counter: int) -> list[str]:
    """Lines showing one frame of ``message`` built by the bench's codec and its CRC by hand."""
    codec = network[message]
    data = codec.encode(values, counter)
    assert codec.data_id is not None
    did = codec.data_id
    crc_in = bytes([did & 0xFF, (did >> 8) & 0xFF]) + bytes(b for i, b in enumerate(data) if i != codec.crc_index)
    crc = e2e_crc(did, data, codec.crc_index)
    if crc != data[codec.crc_index]:
        raise AssertionError(f"{message}: the codec's CRC 0x{data[codec.crc_index]:02X} is not "
                             f"canhil.e2e's 0x{crc:02X}")
    vals = ", ".join(f"{k} = {v}" for k, v in values.items())
    return [
        f"{message} (0x{codec.frame_id:03X}) with {vals}, Counter = {counter}:",
        f"  data bytes            {data.hex(' ').upper()}",
        f"  Counter               byte {codec.counter_byte} bits {codec.counter_bit}..{codec.counter_bit + 3}"
        f" = {counter} (0x{data[codec.counter_byte]:02X} & 0x0F)",
        f"  E2E_DataID            {did} = 0x{did:04X}: low byte 0x{did & 0xFF:02X}, high byte 0x{did >> 8:02X}",
        f"  CRC-8 J1850 input     {crc_in.hex(' ').upper()}  (data id low, high, then bytes 1..7)",
        f"  CRC (byte 0)          0x{crc:02X}  (poly 0x1D, init 0xFF, final xor 0xFF)",
    ]


EXAMPLES: dict[str, dict[str, float | str]] = {
    "ETC_Cmd": {"MotorVoltage": 1.5}, "PTA_ValveCmd": {"Valve": "VACUUM"},
    "Spark_Cmd": {"SparkTorqueMultiplier": 0.75},
    "ETC_Sensor": {"ThrottlePosition": 30.0, "ThrottleSensor2": 3.3, "MotorCurrent": 0.25},
    "PTA_Sensor": {"ThrottleAngle": 40.0},
    "Engine_Status": {"EngineSpeed": 2500.0, "ThrottleAngle": 21.0},
    "Wheel_Speeds": {"DrivenWheelSpeed": 36.0, "UndrivenWheelSpeed": 33.5},
}


def contract_text(role: str, loop: str, network: Network) -> str:
    """The contract of a DUT, as ``canhil contract ROLE --loop LOOP`` prints it."""
    c = contract_of(role, loop)
    node = c.node
    lines = [f"DUT contract: {node} of the {loop} loop ({network.path.name}, "
             f"{network.bitrate // 1000} kbit/s classic CAN, 11-bit ids, DLC 8)", ""]

    def row(message: str, receiver: str | None) -> str:
        codec = network[message]
        cyc = codec.cycle_time_ns
        period = f"{cyc / 1e6:g} ms" if cyc else "event"
        to = f", timeout {TIMEOUT_CYCLES * cyc / 1e6:g} ms" if cyc else ""
        sender = "/".join(codec.senders)
        return (f"  0x{codec.frame_id:03X} {message:<20} from {sender:<6} every {period}{to}, "
                f"E2E data id {codec.data_id}: {_signals(network, message, receiver)}")

    lines.append("Must receive (and check: CRC, counter, DLC 8, timeout):")
    lines += [row(m, node) for m in c.receives]
    lines.append("Must send, from power-up, at the DBC cycle, with CRC and counter:")
    lines += [row(m, None) for m in c.must_send]
    lines.append("May send (verdicts that need them are 'not judged' without them):")
    lines += [row(m, None) for m in c.may_send if m in network.messages]
    lines += ["", "E2E (every message above; after AUTOSAR E2E profile 1):",
              "  byte 0       CRC-8 SAE J1850 (poly 0x1D, init 0xFF, final xor 0xFF; check value 0x4B for "
              "'123456789') over E2E_DataID (low byte, high byte), then bytes 1..7",
              "  bits 8..11   alive counter, +1 per frame of the message, 15 -> 0",
              "  receiver     a wrong CRC or DLC or a repeated counter rejects the frame; a skipped counter "
              "counts lost frames but the frame is used;",
              f"               no good frame for {TIMEOUT_CYCLES} cycles is a timeout; after a bad frame or a "
              f"timeout the message is valid again after {RECOVERY_FRAMES} good frames", ""]
    example = c.must_send[0]
    lines.append("Worked example (computed by canhil.codec, checked against canhil.e2e):")
    lines += ["  " + x for x in worked_example(network, example, EXAMPLES[example], 5)]
    lines.append("")
    lines.append("Timeouts and safe states:")
    if role == "ecu":
        for inp in c.receives:
            lines.append(f"  {inp} invalid (bad CRC/counter/DLC, or silent {timeout_s(network, inp) * 1e3:g} ms): "
                         + "; ".join(f"send {cmd}.{SAFE_VALUES[cmd][0]} = {SAFE_VALUES[cmd][2]}" for cmd in
                                     c.must_send)
                         + f" from the next command frame on, until {RECOVERY_FRAMES} good frames again")
        lines.append("  then resume control (the bench judges: safe value within timeout + 1 command cycle + "
                     "margin after the bench's side falls silent; a non-safe command again within "
                     f"{RECOVERY_FRAMES} input cycles + 1 command cycle + margin after it returns)")
    else:
        for cmd in c.receives:
            if cmd in SAFE_VALUES:
                sig, _, words = SAFE_VALUES[cmd]
                lines.append(f"  {cmd} invalid (bad CRC/counter/DLC, or silent {timeout_s(network, cmd) * 1e3:g} "
                             f"ms): apply {sig} = {words} (DBC: 'Safe state on loss: "
                             f"{safe_state_words(network, cmd)}') until {RECOVERY_FRAMES} good frames again")
        if c.loop.plant_tester == ("Plant_TruthThrottle",):
            lines.append(f"  report it in {SAFE_STATE_SIGNAL[0]}.{SAFE_STATE_SIGNAL[1]} = 1 (optional frame)")
        lines.append(f"  keep sending {', '.join(c.must_send)} throughout (a plant measures even without commands)")
    lines += ["", "Start-up:",
              f"  send {', '.join(c.must_send)} from power-up without waiting for inputs"
              + (" (the safe command while the inputs are not yet valid; ECU_Status.Mode = INIT if sent)"
                 if role == "ecu" else " (the actuator at its safe value until commands are valid)"),
              "  counters may start anywhere; the bench waits (canhil run --dut-wait S) until it sees every "
              "must-send message,",
              f"  then starts its side: the DUT sees its inputs appear after a timeout and must use them after "
              f"{RECOVERY_FRAMES} good frames"]
    return "\n".join(lines)
