"""Validated, frozen configuration (the boundary: everything is checked once, here).

* :mod:`.schema`: the field/validation framework (``spec``, ``parse_section``, ``ConfigError``).
* :mod:`.experiment`: one closed-loop experiment (robot, mpc, case, scenario, sim); its
  robot section in :mod:`.robot`, its mpc section in :mod:`.mpc`, the tracking reference in
  :mod:`.reference`, the checks between its sections in :mod:`.experiment_checks`.
* :mod:`.learning`: ``collect`` and ``train`` configs (their fields in
  :mod:`.learning_schema`).
* :mod:`.study`: the study file of ``flexjoint reproduce``.
"""

from .experiment import (
    SECTIONS,
    CaseConfig,
    Config,
    ElasticConfig,
    MPCConfig,
    OnlineConfig,
    RobotConfig,
    ScenarioConfig,
    SimConfig,
    StateWeights,
    from_text,
    input_weight,
    load,
    state_weight,
    validate_robot,
)
from .files import read_yaml
from .schema import ConfigError, Context

__all__ = [
    "Config",
    "ConfigError",
    "Context",
    "load",
    "from_text",
    "read_yaml",
    "validate_robot",
    "state_weight",
    "input_weight",
    "SECTIONS",
    "RobotConfig",
    "ElasticConfig",
    "MPCConfig",
    "CaseConfig",
    "ScenarioConfig",
    "OnlineConfig",
    "SimConfig",
    "StateWeights",
]
