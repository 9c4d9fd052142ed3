"""The elastic-joint robot: Euler-Lagrange model, elastic laws, equilibrium, integrators.

Public API (stable): :func:`build_robot`, :class:`Robot` (``xdot``, ``gravity``,
``theta_d``, ``rest_state``, ``energy``, ``dynamics``), :class:`StateLayout`.
"""

from .layout import StateLayout
from .robot import Robot, build_robot, rigid_terms, robot_config_from_file

__all__ = ["Robot", "StateLayout", "build_robot", "rigid_terms", "robot_config_from_file"]
