"""A device under test as nodes in virtual time: the same scenario, contract check and judging as
``canhil run --realtime --dut``, deterministic (a DUT model, or a foreign ECU's logic wrapped in a
:class:`canhil.node.Node`, before it goes onto a real bus)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from canhil.dut.contract import contract_of, loop_of_messages
from canhil.dut.judge import contract_check, judge_dut
from canhil.faults import parse_faults
from canhil.node import Node
from canhil.runner.scenario import RunConfig, RunResult, Scenario
from canhil.virtual import VirtualRuntime


def run_virtual_dut(scenario: Scenario, config: RunConfig, role: str, dut_nodes: Sequence[Node],
                    out_dir: Path) -> RunResult:
    """Run ``scenario`` with ``dut_nodes`` in place of the bench's ``role`` node (``ecu`` / ``plant``) in
    virtual time, followed by the contract check; judged as a ``--dut`` run (:func:`judge_dut`)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    config = scenario.config_for(replace(config, dut=role))
    bench = scenario.build(config)
    sent = {t.name.partition(":")[2] for node in bench for t in node.tasks}
    check = contract_check(contract_of(role, loop_of_messages(sent)), scenario.duration_s)
    network = config.net()
    plan = parse_faults(scenario.faults, network).extend(config.faults).extend(parse_faults(check.fault, network))
    nodes = [n for n in bench if n.name != check.contract.node] + list(dut_nodes)
    full_log, log_path = out_dir / "log-dut.blf", out_dir / "log.blf"
    t0 = time.perf_counter()
    with VirtualRuntime(nodes, bitrate=config.bitrate, faults=plan, seed=config.seed, log=full_log) as runtime:
        runtime.run(check.duration_s)
    wall = time.perf_counter() - t0
    verdicts, not_judged, metrics = judge_dut(scenario, config, check, full_log, log_path)
    return RunResult(scenario.name, f"dut:{role}", verdicts, metrics, log_path, scenario.duration_s, wall, [],
                     not_judged)
