"""Raw sensors -> forces, model state and tissue parameters."""

from traction.estimation.compensated import CompensatedEstimator, CompensatedSettings
from traction.estimation.observer import ObserverEstimator, ObserverSettings
from traction.estimation.paper import Estimate, PaperEstimator
from traction.model.params import ModelParams

ESTIMATORS = ("paper", "compensated", "observer")


def make_estimator(name: str, params: ModelParams):
    """An estimator by name for the model ``params``."""
    if name == "paper":
        return PaperEstimator(params)
    if name == "compensated":
        return CompensatedEstimator(params)
    if name == "observer":
        return ObserverEstimator(params)
    raise ValueError(f"unknown estimator {name!r}; known: {list(ESTIMATORS)}")


__all__ = [
    "ESTIMATORS",
    "CompensatedEstimator",
    "CompensatedSettings",
    "Estimate",
    "ObserverEstimator",
    "ObserverSettings",
    "PaperEstimator",
    "make_estimator",
]
