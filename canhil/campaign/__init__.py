"""Robustness campaigns: vehicle instances drawn from a tolerance box, run through the sweep machinery.

:mod:`canhil.campaign.box` holds the generic pieces (a :class:`~canhil.campaign.box.Dimension` of
spread, a :class:`~canhil.campaign.box.ToleranceBox`, corner and space-filling samples). The boxes
of the plants themselves live beside the plants (:mod:`plant_emulator.tolerances`); a scenario
carries the box it is judged over (:attr:`canhil.runner.scenario.Scenario.box`), so the runner never
imports a plant. :mod:`canhil.campaign.runner` draws the instances and runs them through the sweep
machinery (``canhil campaign``), including the margin search outside the box;
:mod:`canhil.campaign.report` writes ``campaign.csv``, the robustness plots and ``index.html``.
"""

from canhil.campaign.box import Dimension, ToleranceBox, Vehicle

__all__ = ["Dimension", "ToleranceBox", "Vehicle"]
