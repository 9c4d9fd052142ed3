"""Names, order and colours of scenarios and designs, in one place for every table and figure.

A scenario not listed here still works: it sorts after the known ones, gets a colour from
``EXTRA_COLORS`` and its name with spaces as label.
"""

from __future__ import annotations

SCENARIOS = {  # name -> (label, colour), in the report's order (sec. 6)
    "nominal": ("nominal", "#1b9e77"),
    "wrong_stiffness": ("wrong stiffness (+20 %)", "#d95f02"),
    "offline_gp_small": ("offline GP, small data", "#7570b3"),
    "offline_gp_rich": ("offline GP, rich data", "#e7298a"),
    "online_gp": ("online GP", "#66a61e"),
    # the harmonic-drive study: what the predictor knows of the true law
    "hd_prior": ("rated linear prior", "#444444"),
    "hd_oracle": ("oracle (true law)", "#1b9e77"),
    "hd_offline_gp_small": ("prior + GP, small data", "#7570b3"),
    "hd_offline_gp_rich": ("prior + GP, rich data", "#e7298a"),
    "hd_online_gp_prior": ("online GP from the prior", "#66a61e"),
    "hd_online_gp_small": ("online GP from small data", "#1f78b4"),
}
EXTRA_COLORS = ["#e6ab02", "#a6761d", "#666666", "#1f78b4", "#b2df8a", "#fb9a99", "#cab2d6"]
JOINT_STYLES = ["-", "--", ":", "-."]
REPORT_DESIGN = "report"  # the report's NMPC design; others are drawn dashed

_assigned: dict[str, str] = {}


def order(scenario: str) -> int:
    """Sort key of a scenario: the report's order, unknown ones last."""
    names = list(SCENARIOS)
    return names.index(scenario) if scenario in names else len(names)


def color(scenario: str) -> str:
    if scenario in SCENARIOS:
        return SCENARIOS[scenario][1]
    if scenario not in _assigned:
        _assigned[scenario] = EXTRA_COLORS[len(_assigned) % len(EXTRA_COLORS)]
    return _assigned[scenario]


def label(scenario: str, extra: str = "") -> str:
    base = SCENARIOS[scenario][0] if scenario in SCENARIOS else scenario.replace("_", " ")
    return f"{base} ({extra})" if extra else base


__all__ = ["SCENARIOS", "JOINT_STYLES", "REPORT_DESIGN", "order", "color", "label"]
