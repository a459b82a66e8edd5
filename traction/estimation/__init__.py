"""Raw sensors -> forces, model state and tissue parameters."""

from traction.estimation.compensated import CompensatedEstimator, CompensatedSettings
from traction.estimation.paper import Estimate, PaperEstimator
from traction.model.params import ModelParams

ESTIMATORS = ("paper", "compensated")


def make_estimator(name: str, params: ModelParams):
    """An estimator by name for the model ``params``."""
    if name == "paper":
        return PaperEstimator(params)
    if name == "compensated":
        return CompensatedEstimator(params)
    raise ValueError(f"unknown estimator {name!r}; known: {list(ESTIMATORS)}")


__all__ = [
    "ESTIMATORS",
    "CompensatedEstimator",
    "CompensatedSettings",
    "Estimate",
    "PaperEstimator",
    "make_estimator",
]
