"""Raw sensors -> forces, model state and tissue parameters."""

from collections.abc import Mapping
from typing import Any

from traction.contracts import Estimate
from traction.estimation.compensated import CompensatedEstimator, CompensatedSettings
from traction.estimation.observer import ObserverEstimator, ObserverSettings
from traction.estimation.paper import PaperEstimator
from traction.estimation.transmission import TransmissionEstimator, TransmissionSettings
from traction.model.params import ModelParams
from traction.settings import SettingsError, override

ESTIMATORS = ("paper", "compensated", "observer", "transmission")


def make_estimator(
    name: str,
    params: ModelParams,
    settings: Mapping[str, Any] | None = None,
    calibration: Any = None,
):
    """An estimator by name for the model ``params``.

    Parameters
    ----------
    name : str
        One of :data:`ESTIMATORS`.
    params : ModelParams
        The model the estimator assumes.
    settings : mapping, optional
        Fields of the estimator's settings (``CompensatedSettings``, ``ObserverSettings``;
        the paper's estimator has none).
    calibration : TransmissionParams, optional
        The instrument's calibration (:mod:`traction.calibration`): the transmission-aware
        estimator's model of the instrument (default: the drawings). The others do not read it.

    Returns
    -------
    Estimator
        ``update(measurement) -> Estimate`` once per period.

    Raises
    ------
    ValueError
        An unknown name; a ``SettingsError`` (a ``ValueError``) for a bad setting.
    """
    settings = dict(settings or {})
    if name == "paper":
        if settings:
            raise SettingsError(f"[estimator] the paper's estimator has no settings: {settings}")
        return PaperEstimator(params)
    if name == "compensated":
        return CompensatedEstimator(params, override(CompensatedSettings(), settings, "estimator"))
    if name == "observer":
        return ObserverEstimator(params, override(ObserverSettings(), settings, "estimator"))
    if name == "transmission":
        return TransmissionEstimator(
            params, override(TransmissionSettings(), settings, "estimator"), calibration
        )
    raise ValueError(f"unknown estimator {name!r}; known: {list(ESTIMATORS)}")


__all__ = [
    "ESTIMATORS",
    "CompensatedEstimator",
    "CompensatedSettings",
    "Estimate",
    "ObserverEstimator",
    "ObserverSettings",
    "PaperEstimator",
    "TransmissionEstimator",
    "TransmissionSettings",
    "make_estimator",
]
