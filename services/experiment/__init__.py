"""Experiments: the paper's NHIR / SHIR / PHIR comparison, run, measured and reported.

:mod:`.runner` runs every (mode, humans, run) combination over one router, :mod:`.metrics`
turns a run's record into numbers, :mod:`.report` writes the table and figures, :mod:`.cli`
is the ``aisle experiment`` and ``aisle experiment-report`` commands.
"""
