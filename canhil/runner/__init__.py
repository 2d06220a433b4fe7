"""The runner: what judges an ECU on the bench, apart from the bench core.

The bench core (``canhil.codec``, ``canhil.e2e``, ``canhil.frames``, ``canhil.node``,
``canhil.simbus``, ``canhil.virtual``, ``canhil.realtime``, ``canhil.faults``, ``canhil.buslog``,
``canhil.logsink``) moves frames; the runner runs scenarios on it and judges them:

- :mod:`canhil.runner.scenario`: scenarios, run configurations, verdicts, the registry (filled
  through the ``canhil.scenarios`` entry point);
- :mod:`canhil.runner.sweep`: parameter sweeps over local processes or a Dask scheduler;
- :mod:`canhil.runner.rtrun`: a scenario in real time, each node its own process;
- :mod:`canhil.runner.report`: the verdict table, ``report.json``, JUnit XML, ``index.html``.

Capabilities built on both have their own subpackages: ``canhil.campaign`` (vehicle instances and
robustness campaigns), ``canhil.dut`` (a device under test), ``canhil.testing`` (the pytest plugin),
``canhil.monitor`` (the live page), ``canhil.isotp`` (ISO-TP for diagnostics).
"""
