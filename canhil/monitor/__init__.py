"""``canhil monitor``: watch a bus (or replay a log) live, in the browser or the terminal.

* :mod:`canhil.monitor.core`: :class:`~canhil.monitor.core.MonitorCore` takes frames in batches
  (:class:`tools.readers.FrameChunk`), decodes them with the vectorized decoder
  (:mod:`tools.vdecode`), keeps the live message table of ``canhil stats`` (:class:`tools.stats.LogStats`,
  its period history bounded), ring buffers of the plotted signals and of the bus load, and the ECU's
  state from ``ECU_Status`` (and the DTCs the diagnostic responses on the bus carry);
* :mod:`canhil.monitor.sources`: where the frames come from, a python-can bus (a receiving thread) or a
  log file replayed at a speed, with pause and seek;
* :mod:`canhil.monitor.server`: the page (aiohttp, one websocket; plotly.js served from the ``plotly``
  wheel's package data, so the page works offline);
* :mod:`canhil.monitor.tui`: the same table and a few sparklines in a terminal (rich).

Nothing here is imported by ``import canhil``: the server and plotting libraries load only when a monitor
runs.
"""
