"""Experiments: the closed loop, its result, metrics, the study, the benchmark.

* :mod:`.simulate`: :func:`~.simulate.run` (the closed loop) and the API's ``simulate``.
* :mod:`.results`: :class:`~.results.RunResult` and its HDF5 file.
* :mod:`.metrics`: pure functions of a trajectory.
* :mod:`.reproduce`: the whole study; :mod:`.bench`: fast vs reference timings.
* :mod:`.commands`: the bodies of ``simulate`` and ``check-config``.
"""
