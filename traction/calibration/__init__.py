"""The instrument's calibration, as a lab runs it before an experiment.

:func:`calibrate` drives any plant with the rig's reference sensors through the scripted
excitation (:mod:`.excitation`), fits the transmission model (:mod:`traction.model.transmission`)
to it (:mod:`.fit`) and returns a :class:`~.store.Calibration` (written by :mod:`.store` as
``calibration.toml``). :func:`for_simulated` is what a run on a simulated plant uses when it is
asked for the transmission-aware estimator without a file: the same seed's instrument,
calibrated on the bench rig, kept in the build cache.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from pathlib import Path
from typing import Any

from traction.calibration.excitation import ExcitationError, ExcitationSettings, run_excitation
from traction.calibration.fit import CalibrationError, FitResult, FitSettings, fit
from traction.calibration.store import (
    Calibration,
    check_instrument,
    instrument_id,
    read,
    simulated_id,
    write,
)
from traction.model.params import ModelParams
from traction.model.transmission import TransmissionParams

#: bump when the excitation or the fit changes what they produce (the cache's key)
METHOD_VERSION = 2

log = logging.getLogger("traction")


def calibrate(
    plant: Any,
    forceps: ModelParams,
    theta_deg: float | None = None,
    excitation: ExcitationSettings | None = None,
    fit_settings: FitSettings | None = None,
    seed: int | None = None,
) -> tuple[Calibration, FitResult, Any]:
    """Calibrate the instrument behind ``plant`` (any Plant with the rig's reference sensors).

    Returns (calibration, the fit's result, the recording). Raises ``ExcitationError`` or
    ``CalibrationError`` (one line each) when the plant cannot be excited or the fit fails.
    """
    rec = run_excitation(plant, excitation, seed)
    nominal = TransmissionParams.nominal(forceps, theta_deg)
    result = fit(rec, nominal, fit_settings)
    cal = Calibration(
        result.params,
        instrument_id(plant),
        result.residual_rms,
        rec.duration_s,
    )
    return cal, result, rec


def rig_settings(settings: Any) -> Any:
    """A simulated plant's settings on the calibration rig: the same instrument (forceps,
    departures, sensors) grasping the bench's pressure sensor on its elastic, with the rig's
    reference sensors."""
    from traction.plant.sim.settings import preset

    bench = preset("bench")
    return dataclasses.replace(
        settings,
        tissue=bench.tissue,
        reference=dataclasses.replace(settings.reference, enabled=True),
    )


def _cache_path(settings: Any, seed: int) -> Path:
    from traction.buildcache import cache_dir
    from traction.settings import to_dict

    key = {
        "id": simulated_id(settings, seed),
        "method": METHOD_VERSION,
        "sensors": [to_dict(settings.camera), to_dict(settings.gauge), to_dict(settings.encoder)],
        "period": settings.period_s,
        "theta": settings.forceps.theta_deg,
    }
    h = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return cache_dir() / "calibration" / f"sim-{seed}-{h}.toml"


def for_simulated(settings: Any, seed: int) -> Calibration:
    """The calibration of the simulated instrument ``(settings, seed)``: read from the cache,
    else made on the rig (about a minute of plant time, seconds of wall time) and cached."""
    from traction.plant.sim.simulated import SimulatedPlant

    path = _cache_path(settings, seed)
    if path.is_file():
        try:
            return dataclasses.replace(read(path), source=f"cached: {path}")
        except Exception as exc:  # a damaged cache entry: make it again
            log.warning("calibration cache %s unreadable (%s): calibrating again", path, exc)
    rig = rig_settings(settings)
    plant = SimulatedPlant(rig, seed=seed)
    cal, _, _ = calibrate(plant, settings.forceps, settings.forceps.theta_deg, seed=seed)
    # the instrument's id is the experiment's settings' (the rig's tissue is not the instrument)
    cal = dataclasses.replace(cal, instrument=simulated_id(settings, seed))
    try:
        write(path, cal)
    except OSError as exc:
        log.warning("calibration cache %s not written: %s", path, exc)
    return dataclasses.replace(cal, source=f"calibrated on the rig now, cached: {path}")


__all__ = [
    "Calibration",
    "CalibrationError",
    "ExcitationError",
    "ExcitationSettings",
    "FitSettings",
    "calibrate",
    "check_instrument",
    "for_simulated",
    "instrument_id",
    "read",
    "rig_settings",
    "write",
]
