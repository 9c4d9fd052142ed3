"""Physical limits of a set-point move (minimum time T*, minimum settling time).

* :mod:`.ocp`: the free-time optimal-control problems (CasADi + IPOPT).
* :mod:`.verify`: their re-simulation checks.
* :mod:`.store`: the limits HDF5 file and when a stored one can be reused.
* :mod:`.command`: ``flexjoint limits``, the study stage and the report's ratios.
"""

from .ocp import min_time
from .results import LimitsError, MinTimeResult, SettlingResult
from .settling import min_settling

__all__ = ["LimitsError", "MinTimeResult", "SettlingResult", "min_time", "min_settling"]
