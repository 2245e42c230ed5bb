"""Sweeps: one campaign per cell of a matrix of strategies, scenes, events and seeds.

:mod:`.spec` (the sweep file and its cells), :mod:`.run` (the cells in processes or on a
Dask cluster), :mod:`.report` (the summary and its plots), :mod:`.compare` (every memory
side by side: ``docs/strategies.md``).
"""
