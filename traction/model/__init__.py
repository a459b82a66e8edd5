"""The symbolic CasADi model: one source of truth for geometry, tissue and state space."""

from traction.model.geometry import gain_schedule, grasp_ratio, linkage_span
from traction.model.params import ModelParams
from traction.model.statespace import LinearModel, TractionModel, paper_state_space
from traction.model.tissue import KelvinVoigt, StrainStiffening, TissueLaw, get_law

__all__ = [
    "KelvinVoigt",
    "LinearModel",
    "ModelParams",
    "StrainStiffening",
    "TissueLaw",
    "TractionModel",
    "gain_schedule",
    "get_law",
    "grasp_ratio",
    "linkage_span",
    "paper_state_space",
]
