"""Any device under test: the bench as a HIL rig for somebody else's ECU or plant.

``canhil run SCENARIO --realtime --dut ecu`` (or ``plant``) starts only the other side and the
tester; the DUT is whatever speaks the DBC on the bus. This package holds what that needs, as
small functions the CLI and the pytest plugin call:

* :mod:`canhil.dut.contract`: what a DUT of a role must receive and send on a loop, from the DBC
  (:func:`~canhil.dut.contract.contract_of`, :func:`~canhil.dut.contract.contract_text`,
  :func:`~canhil.dut.contract.loop_of_messages`);
* :mod:`canhil.dut.wait`: wait, bounded, until the DUT's frames are on the bus
  (:func:`~canhil.dut.wait.wait_for_dut`);
* :mod:`canhil.dut.judge`: the contract check appended to a scenario (the bench's side falls silent,
  the DUT must reach its safe state and recover: :func:`~canhil.dut.judge.contract_check`), the
  DUT's E2E and cycle verdicts, and the verdicts that cannot be judged because they need frames the
  DUT does not send (:func:`~canhil.dut.judge.split_not_judged`, all of it in
  :func:`~canhil.dut.judge.judge_dut`);
* :mod:`canhil.dut.virtual`: DUT nodes in virtual time, judged the same way
  (:func:`~canhil.dut.virtual.run_virtual_dut`).

``canhil.runner.rtrun.run_realtime(..., dut="ecu", dut_wait_s=S)`` is the real-time run.
"""

from canhil.dut.contract import DUT_ROLES, LOOPS, Contract, contract_of, contract_text, loop_of_messages
from canhil.dut.judge import ContractCheck, contract_check, contract_verdicts, judge_dut, split_not_judged
from canhil.dut.wait import wait_for_dut

__all__ = ["DUT_ROLES", "LOOPS", "Contract", "ContractCheck", "contract_check", "contract_of", "contract_text",
           "contract_verdicts", "judge_dut", "loop_of_messages", "split_not_judged", "wait_for_dut"]
