"""flexjoint: learning-based NMPC for robots with nonlinear elastic joints.

Importing the package imports no solver and no plotting library; the heavy modules
(:mod:`flexjoint.model`, :mod:`flexjoint.mpc`, :mod:`flexjoint.plotting`) are imported on use.
"""

__version__ = "0.1.0"
SCHEMA_VERSION = 1
