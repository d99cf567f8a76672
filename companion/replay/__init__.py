"""Post-flight analysis: log summaries, plots, reports, what-if reruns.

- `loader`: selected cycle fields of a log as numpy columns (fast path for finished logs).
- `summary`: the figures of one log and the side-by-side table.
- `plots`, `report`: PNG figures and the self-contained HTML page (matplotlib).
- `rerun`: the log side of a what-if rerun (gains file, the flown segment, the rows); the
  simulated side is ``hil.rerun``, which ``companion.cli`` hands ``replay --rerun`` to.
- `export`: a copy of a log with Foxglove ``/tf`` and ``/scene`` topics.
- `cli`: ``companion replay``.

The metrics themselves (ISE, RMS/max error, effort, chattering) are
``companion.metrics``, shared with ``companion compare``.
"""
