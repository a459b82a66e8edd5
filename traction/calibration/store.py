"""``calibration.toml``: an instrument's calibration, written and read back.

The file holds, for one instrument (``[instrument] id``: a simulated instrument's seed and the
settings its departures are drawn from, or a device's HELLO id) at one grasping angle, each
value of :data:`~traction.model.transmission.PARAMETERS` with its uncertainty (a 95 %
half-width), which of them the fit identified, the fit's residuals, and the data it came from
(a CSV beside it, named and hashed in ``[data]``). Reading it checks every value; running with
it checks that the plant is the instrument it was made on.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import hashlib
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from traction.model.transmission import NAMES, TransmissionParams
from traction.settings import SettingsError, load_toml

FORMAT = 1


@dataclasses.dataclass(frozen=True)
class Calibration:
    """A calibration as the toolkit uses it: the parameters, the instrument they belong to,
    and the record (residuals, plant time, the data file)."""

    params: TransmissionParams
    instrument: str
    residual_rms: Mapping[str, float] = dataclasses.field(default_factory=dict)
    plant_time_s: float = math.nan
    source: str = ""  # the file it was read from ("" if made in this process)
    data_file: str = ""

    def to_meta(self) -> dict[str, Any]:
        """What ``meta.json`` stores of it (enough to rebuild the estimator's model)."""
        return {
            "instrument": self.instrument,
            "theta_deg": self.params.theta_deg,
            "source": self.source,
            "values": dict(self.params.values),
            "uncertainty": dict(self.params.uncertainty),
            "identified": list(self.params.identified),
            "residual_rms": dict(self.residual_rms),
            "plant_time_s": self.plant_time_s if math.isfinite(self.plant_time_s) else None,
        }

    @staticmethod
    def from_mapping(data: Mapping[str, Any], where: str = "calibration") -> Calibration:
        """From ``to_meta``'s form or a lab file's ``[calibration]`` table of values."""
        if not isinstance(data, Mapping):
            raise SettingsError(f"{where}: expected a table, got {type(data).__name__}")
        for key in ("values", "uncertainty"):
            if not isinstance(data.get(key), Mapping):
                raise SettingsError(f"{where}: [{key}] must be a table of numbers")
        ident = data.get("identified", ())
        if not isinstance(ident, list | tuple) or not all(isinstance(n, str) for n in ident):
            raise SettingsError(f"{where}: identified must be a list of parameter names")
        th = data.get("theta_deg")
        if isinstance(th, bool) or not isinstance(th, int | float):
            raise SettingsError(f"{where}: theta_deg = {th!r}: expected a number of degrees")
        pt = data.get("plant_time_s")
        if pt is not None and (isinstance(pt, bool) or not isinstance(pt, int | float)):
            raise SettingsError(f"{where}: plant_time_s = {pt!r}: expected seconds")
        try:
            params = TransmissionParams(
                data["values"],
                data["uncertainty"],
                float(data["theta_deg"]),
                tuple(data.get("identified", ())),
            )
        except KeyError as exc:
            raise SettingsError(f"{where}: missing {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise SettingsError(f"{where}: {exc}") from None
        return Calibration(
            params,
            str(data.get("instrument", "")),
            dict(data.get("residual_rms", {})),
            math.nan if pt is None else float(pt),
            str(data.get("source", "")),
        )


def instrument_id(plant: Any) -> str:
    """Which instrument ``plant`` is: ``device:<id>`` for a device that said HELLO,
    ``simulated:<seed>:<fingerprint of the forceps and departures>`` for a simulated one
    (its tissue and sensors' noise do not change the instrument), else ``unknown``."""
    hello = getattr(plant, "hello", None)
    if hello is not None and hasattr(hello, "device_id"):
        return f"device:{int(hello.device_id)}"
    settings = getattr(plant, "settings", None)
    seed = getattr(plant, "seed", None)
    if settings is not None and seed is not None and hasattr(settings, "departures"):
        return simulated_id(settings, int(seed))
    return "unknown"


def simulated_id(settings: Any, seed: int) -> str:
    from traction.settings import to_dict

    # the grasping angle is how the instrument is used, not which instrument it is
    forceps = {k: v for k, v in to_dict(settings.forceps).items() if k != "theta_deg"}
    what = {"forceps": forceps, "departures": to_dict(settings.departures)}
    digest = hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()[:12]
    return f"simulated:{seed}:{digest}"


def check_instrument(cal: Calibration, plant_id: str) -> None:
    """A calibration made on another instrument, or naming none, is refused (one line)."""
    if plant_id == "unknown":
        return
    if not cal.instrument:
        raise SettingsError(
            f"{cal.source or 'the calibration'} names no instrument: it cannot be checked "
            f"against this plant ({plant_id!r})"
        )
    if cal.instrument != plant_id:
        where = cal.source or "the calibration"
        raise SettingsError(
            f"{where} is for instrument {cal.instrument!r}, but this plant is {plant_id!r}: "
            "calibrate this instrument (traction calibrate) or give its own file"
        )


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        if isinstance(v, float) and not math.isfinite(v):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def write(
    path: str | Path,
    cal: Calibration,
    data: Mapping[str, np.ndarray] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``cal`` to ``path`` (and the recording ``data`` to a CSV beside it); returns the
    path. Written whole or not at all (a temporary file renamed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data_name, digest, rows = "", "", 0
    if data is not None:
        csv_path = path.with_name(path.stem + "_data.csv")
        cols = list(data)
        tmp = csv_path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            for row in zip(*(np.asarray(data[c]).tolist() for c in cols), strict=True):
                w.writerow([f"{v:.9g}" if isinstance(v, float) else v for v in row])
        tmp.replace(csv_path)
        data_name = csv_path.name
        digest = hashlib.sha256(csv_path.read_bytes()).hexdigest()
        rows = len(np.asarray(data[cols[0]]))
    p = cal.params
    now = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    lines = [
        "# An instrument's calibration, written by `traction calibrate` (the values are in the",
        "# transmission model's terms: traction.model.transmission; uncertainties are 95 %",
        "# half-widths). Give it to a run with --calibration FILE or a lab file's [calibration].",
        f"format = {FORMAT}",
        "",
        "[instrument]",
        f"id = {_toml_value(cal.instrument)}",
        f"theta_deg = {_toml_value(p.theta_deg)}",
        f"plant_time_s = {_toml_value(cal.plant_time_s)}",
        f"written = {_toml_value(now)}",
        f"identified = {_toml_value(list(p.identified))}",
    ]
    for k, v in (extra or {}).items():
        lines.append(f"{k} = {_toml_value(v)}")
    lines += ["", "[values]"] + [f"{n} = {_toml_value(p.values[n])}" for n in NAMES]
    lines += ["", "[uncertainty]"] + [f"{n} = {_toml_value(p.uncertainty[n])}" for n in NAMES]
    lines += ["", "[residuals]"] + [
        f"{k} = {_toml_value(float(v))}" for k, v in cal.residual_rms.items()
    ]
    if data_name:
        lines += [
            "",
            "[data]",
            f"file = {_toml_value(data_name)}",
            f"sha256 = {_toml_value(digest)}",
        ]
        lines.append(f"rows = {rows}")
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    return path


def read(path: str | Path) -> Calibration:
    """Read a ``calibration.toml``: a ``SettingsError`` (one line, naming the file) for a file
    that is missing, not TOML, of another format, or has a bad value."""
    path = Path(path)
    if path.is_dir():
        raise SettingsError(f"{path}: a folder, not a calibration file (its calibration.toml?)")
    if not path.exists():
        raise SettingsError(f"{path}: no such calibration file (make one: traction calibrate)")
    if not path.is_file():  # a FIFO, a device: load_toml names it
        raise SettingsError(f"{path}: not a regular file, not a calibration file")
    doc = load_toml(path)
    if doc.get("format") != FORMAT:
        raise SettingsError(
            f"{path}: not a traction calibration (format = {doc.get('format')!r}, want {FORMAT})"
        )
    unknown = sorted(
        set(doc) - {"format", "instrument", "values", "uncertainty", "residuals", "data"}
    )
    if unknown:
        raise SettingsError(f"{path}: unknown tables {unknown}")
    inst = doc.get("instrument", {})
    if not isinstance(inst, dict) or "theta_deg" not in inst:
        raise SettingsError(f"{path}: [instrument] needs theta_deg")
    if not isinstance(inst.get("id"), str) or not inst["id"].strip():
        raise SettingsError(
            f"{path}: [instrument] id is missing: a calibration names its instrument"
        )
    cal = Calibration.from_mapping(
        {
            "values": doc.get("values", {}),
            "uncertainty": doc.get("uncertainty", {}),
            "theta_deg": inst["theta_deg"],
            "identified": inst.get("identified", []),
            "instrument": inst.get("id", ""),
            "residual_rms": doc.get("residuals", {}),
            "plant_time_s": inst.get("plant_time_s", math.nan),
            "source": str(path),
        },
        str(path),
    )
    data = doc.get("data", {})
    return dataclasses.replace(cal, data_file=str(path.with_name(data["file"])) if data else "")
