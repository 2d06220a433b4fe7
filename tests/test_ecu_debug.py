"""``ECU_Debug``: the sliding variable and estimator states on the bus (issue #13).

The message's contract (DBC), the per-controller layouts and their round trip,
the ECU node's transmission (and its fallback for a controller without
``debug_values``), and the values decoded from a HIL log against the ECU's own
estimate in ``ECU_Estimates``.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from canhil.codec import Network, default_network
from canhil.runner.scenario import RunConfig, load_scenarios
from canhil.virtual import FrameRecorder, VirtualRuntime
from ecu.debug import DEBUG_LAYOUTS, RAW_MAX, RAW_NOT_AVAILABLE, SOURCE_NONE, SOURCES, from_raw, to_raw
from ecu.node import LOOP_CONTROLLERS, PtaEcuNode
from ecu.pta_controller import PtaPidController, PtaSlidingModeController
from hil_tests.common import log_of
from hil_tests.plots import debug_signals, existence_share

DEG = math.pi / 180.0


@pytest.fixture(scope="module")
def network() -> Network:
    return default_network()


def test_dbc_contract(network: Network) -> None:
    codec = network["ECU_Debug"]
    assert codec.senders == ["ECU"]
    assert codec.cycle_time_ns == 10_000_000
    assert codec.protected and codec.crc_index == 0
    assert (codec.counter_byte, codec.counter_bit) == (1, 0)
    assert codec.data_id == 0x1000 + codec.frame_id
    ids = [c.data_id for c in network.messages.values()]
    assert ids.count(codec.data_id) == 1
    message = network.db.get_message_by_name("ECU_Debug")
    table = message.get_signal_by_name("Source").choices
    assert table is not None
    choices = {int(k): str(v) for k, v in table.items()}
    for (loop, controller), (code, _, _) in DEBUG_LAYOUTS.items():
        assert choices[code].replace("_", "-").lower().endswith(controller.replace("_", "-")), (loop, code)
    assert choices[SOURCE_NONE] == "NONE"


def dbc_comment_scales(comment: str) -> dict[int, tuple[str, tuple[float | None, float | None, float | None]]]:
    """``{Source code: (name, scales)}`` as the ``ECU_Debug`` comment states them (``None``: "none")."""
    text = comment[comment.index("Scales (s, State1, State2): ") + len("Scales (s, State1, State2): "):]
    text = text[:text.index(". Table:")]
    stated: dict[int, tuple[str, tuple[float | None, float | None, float | None]]] = {}
    for entry in text.split("; "):
        head = re.match(r"(\d+) ([A-Z_]+)(?: \([^)]*\))? (.*)", entry)
        assert head, entry
        parts = head.group(3).split(", ")
        assert len(parts) == 3, entry
        numbers = [re.findall(r"(?<![\w^])(\d+(?:\.\d+)?)(?![\w./])", part) for part in parts]
        scales = tuple(float(n[-1]) if n else None for n in numbers)
        stated[int(head.group(1))] = (head.group(2), scales)  # type: ignore[assignment]
    return stated


def test_dbc_comment_states_the_layout_scales(network: Network) -> None:
    """The DBC's ``ECU_Debug`` comment (what a user of another tool reads) and ``DEBUG_LAYOUTS`` (what
    the ECU sends and the tester decodes with) state the same SI value of one count per source."""
    message = network.db.get_message_by_name("ECU_Debug")
    table = message.get_signal_by_name("Source").choices
    assert message.comment is not None and table is not None
    stated = dbc_comment_scales(message.comment)
    choices = {int(k): str(v) for k, v in table.items()}
    assert set(stated) == {code for code, _, _ in DEBUG_LAYOUTS.values()}
    for key, (code, scales, _) in DEBUG_LAYOUTS.items():
        name, said = stated[code]
        assert name == choices[code], (key, name)
        for value, scale in zip(said, scales, strict=True):
            assert value is None or value == scale, (key, said, scales)
        assert sum(v is None for v in said) <= 1, (key, said)


def test_dbc_comment_parser_sees_a_wrong_scale(network: Network) -> None:
    comment = network.db.get_message_by_name("ECU_Debug").comment
    assert comment is not None
    assert "disturbance 0.5 rad/s^2" in comment
    assert dbc_comment_scales(comment.replace("disturbance 0.5 rad/s^2", "disturbance 5 rad/s^2"))[0][1][2] == 5.0


def test_every_controller_has_a_layout() -> None:
    for loop, controllers in LOOP_CONTROLLERS.items():
        for controller in controllers:
            if controller != "none":
                assert (loop, controller) in DEBUG_LAYOUTS
    codes = [code for code, _, _ in DEBUG_LAYOUTS.values()]
    assert len(set(codes)) == len(codes) and SOURCE_NONE not in codes
    assert {SOURCES[c] for c in codes} == set(DEBUG_LAYOUTS)


@pytest.mark.parametrize("value, scale", [(1.2345, 0.001), (-7.0, 0.01), (16000.0, 1.0), (0.0, 0.5)])
def test_raw_round_trip(value: float, scale: float) -> None:
    raw = to_raw(value, scale)
    assert abs(from_raw(raw, scale) - value) <= 0.5 * scale + 1e-12


def test_raw_not_available_and_clamped() -> None:
    assert to_raw(math.nan, 0.001) == RAW_NOT_AVAILABLE
    assert to_raw(math.inf, 0.001) == RAW_NOT_AVAILABLE
    assert math.isnan(from_raw(RAW_NOT_AVAILABLE, 0.001))
    assert to_raw(1e9, 1.0) == RAW_MAX
    assert to_raw(-1e9, 1.0) == -RAW_MAX


def test_pta_controllers_debug_values_are_si() -> None:
    smc = PtaSlidingModeController()
    for _ in range(30):
        smc.step(20.0, 40.0)
    s, rate, damping = smc.debug_values()
    assert s == pytest.approx(smc.surface * DEG)
    assert rate == pytest.approx(smc.rate_estimate * DEG)
    assert damping == pytest.approx(smc.hold_damping)
    pid = PtaPidController()
    pid.step(20.0, 40.0)
    s, rate, integral = pid.debug_values()
    assert math.isnan(s) and rate == pytest.approx(pid.rate_estimate * DEG)
    assert integral == pytest.approx(pid.integral * DEG)


class _NoDebug:
    """A controller without ``debug_values`` (wraps the SMC: steps and estimates only)."""

    def __init__(self) -> None:
        self.inner = PtaSlidingModeController()

    @property
    def rate_estimate(self) -> float:
        return self.inner.rate_estimate

    def step(self, angle_deg: float, setpoint_deg: float) -> str:
        return self.inner.step(angle_deg, setpoint_deg)

    def reset(self) -> None:
        self.inner.reset()


def _debug_frames(network: Network, ecu: PtaEcuNode) -> list[dict]:
    from ecu_sim_plants import DriverNode

    from canhil.node import Node

    class Sensor(Node):
        def __init__(self) -> None:
            super().__init__(network, "PLANT")
            self.transmit("PTA_Sensor", lambda t: {"ThrottleAngle": 30.0})

    recorder = FrameRecorder()
    VirtualRuntime([Sensor(), ecu, DriverNode(network, lambda t: 40.0)], listeners=[recorder]).run(0.2)
    codec = network["ECU_Debug"]
    return [codec.decode(f.data, choices=True) for _, f in recorder.frames
            if f.arbitration_id == codec.frame_id and codec.check(f.data) is None]


def test_node_sends_the_controllers_values(network: Network) -> None:
    frames = _debug_frames(network, PtaEcuNode(network, "smc"))
    assert len(frames) >= 19
    assert all(f["Source"] == "PTA_SMC" for f in frames)
    damping = [from_raw(f["DebugState2"], 0.001) for f in frames]
    assert damping[-1] == pytest.approx(16.0, abs=0.002)  # the nominal a_h = 2·0.8·10 (no coast seen)


@pytest.mark.parametrize("controller", ["none", "wrapped"])
def test_node_without_debug_values_sends_not_available(network: Network, controller: str) -> None:
    ecu = PtaEcuNode(network, "none" if controller == "none" else "smc")
    if controller == "wrapped":
        try:
            ecu.controller = _NoDebug()  # type: ignore[assignment]
        except TypeError:  # the compiled node checks the attribute's type
            pytest.skip("compiled ECU node: its controller attribute only takes the PTA controllers")
    frames = _debug_frames(network, ecu)
    assert frames and all(f["Source"] == "NONE" for f in frames)
    assert all(f[k] == RAW_NOT_AVAILABLE for f in frames for k in ("DebugSurface", "DebugState1", "DebugState2"))


def test_pta_step_log_decodes_to_the_ecu_estimate(tmp_path: Path) -> None:
    scenario = replace(load_scenarios()["pta_step"], plot=None)
    config = RunConfig(controller="smc")
    result = scenario.run(config, tmp_path)
    log = log_of(result.log_path, config)
    dbg = debug_signals(log)
    est = log["ECU_Estimates"]
    assert dbg.t.size == est.t.size > 400
    assert dbg.labels[0] == "s rad/s"
    np.testing.assert_allclose(dbg.state1, est["ThrottleRateEstimate"] * DEG, atol=0.05 * DEG + 0.0005)
    _, _, share = existence_share(dbg.t, dbg.surface, 0.05 * float(np.nanmax(np.abs(dbg.surface))))
    assert share > 0.5
