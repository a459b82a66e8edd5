"""Linear MPC built from the symbolic model, solved by OSQP."""

from traction.mpc.controller import (
    MPC,
    STATUS_ESTIMATE_FALLBACK,
    STATUS_OK,
    STATUS_RESOLVED,
    STATUS_SOLVER_FALLBACK,
    MPCSettings,
)
from traction.mpc.qp import CondensedQP, Limits, Weights, prediction

__all__ = [
    "MPC",
    "STATUS_ESTIMATE_FALLBACK",
    "STATUS_OK",
    "STATUS_RESOLVED",
    "STATUS_SOLVER_FALLBACK",
    "CondensedQP",
    "Limits",
    "MPCSettings",
    "Weights",
    "prediction",
]
