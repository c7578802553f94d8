"""Visual predictive control: the condensed QP (EQfinal), its pieces, and solver workspaces."""

from lapctl.vpc.presets import PRESETS, Preset, get_preset
from lapctl.vpc.problem import QP, TipInputs, VpcInputs, VpcParams
from lapctl.vpc.solvers import (
    DaqpWorkspace,
    PiqpWorkspace,
    QpsolversWorkspace,
    Workspace,
    make_workspace,
)

__all__ = [
    "PRESETS",
    "QP",
    "DaqpWorkspace",
    "PiqpWorkspace",
    "Preset",
    "QpsolversWorkspace",
    "TipInputs",
    "VpcInputs",
    "VpcParams",
    "Workspace",
    "get_preset",
    "make_workspace",
]
