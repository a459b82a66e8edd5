"""A simulated instrument's truth in the transmission model's terms (for checking a
calibration against ``plant.draws``: tests, the coverage benchmark, ``calibrate``'s report)."""

from __future__ import annotations

from typing import Any

from traction.model.geometry import grasp_ratio


def truth_of(plant: Any) -> dict[str, float]:
    """The values a perfect calibration of ``plant`` (a ``SimulatedPlant``, after ``reset``)
    would give, in :data:`traction.model.transmission.NAMES` terms (the camera's millimetres;
    the seal's and the spring guide's friction as their sum, which is what a fit resolves)."""
    s = plant.settings
    d = s.departures
    draws = plant.draws
    scale = draws.get("camera_scale", 1.0)
    ks = draws.get("truth_ks_N_per_mm", s.forceps.ks_N_per_mm)
    out = {
        "G": grasp_ratio(plant.truth_params),
        "ks_N_per_mm": ks / scale,
        "spring_n_per_mm": draws.get("spring_nonlinearity", 0.0) / scale,
        "sheath_mu_theta": d.sheath_mu_theta if d.sheath_friction else 0.0,
        "sheath_coulomb_N": (d.sheath_coulomb_N if d.sheath_friction else 0.0)
        + (d.spring_hyst_N if d.spring_hysteresis else 0.0),
        "spring_hyst_N": d.spring_hyst_N if d.spring_hysteresis else 0.0,
        "backlash_upper_mm": draws.get("backlash_upper_mm", 0.0),
        "backlash_lower_mm": draws.get("backlash_lower_mm", 0.0),
        "gauge_zero_N": draws.get("gauge_bias_N", 0.0),
        "gauge_drift_N_per_s": draws.get("gauge_drift_N_per_s", 0.0),
        "gauge_gain": 1.0,
        "gauge_tau_s": d.gauge_tau_s if d.sensor_imperfections else 0.0,
        "camera_offset_mm": draws.get("camera_offset_mm", 0.0),
    }
    return out
