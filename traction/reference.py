"""Force references F_g*(t), F_p*(t) with a preview over a time grid.

The PID looks only at the present (as in the paper); the MPC reads :meth:`Reference.preview`.
"""

from __future__ import annotations

import abc
import bisect
import dataclasses
import math

import numpy as np


class Reference(abc.ABC):
    """A pair of force targets over time, in N."""

    duration_s: float

    @abc.abstractmethod
    def preview(self, times_s: np.ndarray) -> np.ndarray:
        """Targets at ``times_s``: array of shape (len(times_s), 2), columns [F_g*, F_p*]."""

    def at(self, t_s: float) -> tuple[float, float]:
        fg, fp = self.preview(np.array([t_s]))[0]
        return float(fg), float(fp)

    def describe(self) -> dict:
        return {"type": type(self).__name__}


@dataclasses.dataclass(frozen=True)
class PiecewiseLinear(Reference):
    """Linear interpolation between knots; held constant after the last knot."""

    times_s: tuple[float, ...]
    Fg_N: tuple[float, ...]
    Fp_N: tuple[float, ...]
    name: str = "piecewise"

    def __post_init__(self) -> None:
        n = len(self.times_s)
        if n < 1 or len(self.Fg_N) != n or len(self.Fp_N) != n:
            raise ValueError("PiecewiseLinear: times_s, Fg_N and Fp_N need the same length >= 1")
        vals = [*self.times_s, *self.Fg_N, *self.Fp_N]
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"PiecewiseLinear {self.name!r}: knots must be finite, got {vals}")
        if any(b <= a for a, b in zip(self.times_s, self.times_s[1:], strict=False)):
            raise ValueError(f"PiecewiseLinear {self.name!r}: times_s must increase strictly")

    @property
    def duration_s(self) -> float:  # type: ignore[override]
        return self.times_s[-1]

    def preview(self, times_s: np.ndarray) -> np.ndarray:
        t = np.asarray(times_s, dtype=float)
        out = np.empty((t.size, 2))  # (column_stack's result, at half its cost)
        out[:, 0] = np.interp(t, self.times_s, self.Fg_N).ravel()
        out[:, 1] = np.interp(t, self.times_s, self.Fp_N).ravel()
        return out

    def at(self, t_s: float) -> tuple[float, float]:
        """The targets at one time: ``np.interp``'s arithmetic, in plain floats (the loop
        asks every period; numpy's call costs ten times as much for one point)."""
        return _interp(t_s, self.times_s, self.Fg_N), _interp(t_s, self.times_s, self.Fp_N)

    def describe(self) -> dict:
        return {"type": "PiecewiseLinear", "name": self.name, **dataclasses.asdict(self)}


@dataclasses.dataclass(frozen=True)
class Sinusoid(Reference):
    """``offset + amplitude * sin(2 pi f (t - start))`` on one channel after ``start_s``
    (``offset`` before), the other channel held at ``other_N``."""

    channel: str  # "Fg" or "Fp"
    amplitude_N: float
    frequency_hz: float
    offset_N: float = 0.0
    other_N: float = 0.0
    start_s: float = 0.0
    duration_s: float = 30.0

    def __post_init__(self) -> None:
        if self.channel not in ("Fg", "Fp"):
            raise ValueError(f"Sinusoid.channel = {self.channel!r}; must be 'Fg' or 'Fp'")
        if not (math.isfinite(self.frequency_hz) and self.frequency_hz > 0):
            raise ValueError(f"Sinusoid.frequency_hz = {self.frequency_hz!r} must be > 0")

    def preview(self, times_s: np.ndarray) -> np.ndarray:
        t = np.asarray(times_s, dtype=float)
        phase = 2 * np.pi * self.frequency_hz * np.maximum(t - self.start_s, 0.0)
        wave = self.offset_N + self.amplitude_N * np.sin(phase)
        other = np.full_like(t, self.other_N)
        return np.column_stack([wave, other] if self.channel == "Fg" else [other, wave])

    def describe(self) -> dict:
        return {"type": "Sinusoid", **dataclasses.asdict(self)}


@dataclasses.dataclass(frozen=True)
class Scaled(Reference):
    """Another reference with its F_p* multiplied by ``Fp_scale`` (and F_g* by ``Fg_scale``):
    the same experiment at forces a weaker tissue can bear (``studies.base.fit_to_grip``)."""

    inner: Reference
    Fp_scale: float = 1.0
    Fg_scale: float = 1.0

    def __post_init__(self) -> None:
        for k in ("Fp_scale", "Fg_scale"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"Scaled.{k} = {v!r} must be a finite number > 0")

    @property
    def duration_s(self) -> float:  # type: ignore[override]
        return self.inner.duration_s

    def preview(self, times_s: np.ndarray) -> np.ndarray:
        return self.inner.preview(times_s) * np.array([self.Fg_scale, self.Fp_scale])

    def describe(self) -> dict:
        return {
            "type": "Scaled",
            "Fp_scale": self.Fp_scale,
            "Fg_scale": self.Fg_scale,
            "inner": self.inner.describe(),
        }


def traction_profile(Fg_N: float = 0.2, Fp_N: float = 2.0) -> PiecewiseLinear:
    """The paper's simultaneous traction profile: 0-5 s F_g* ramp, 5-8 s hold,
    8-18 s F_p* ramp with F_g* held, 18-25 s hold.

    Parameters
    ----------
    Fg_N, Fp_N : float
        The grasping and pulling targets reached, N.

    Returns
    -------
    PiecewiseLinear
    """
    return PiecewiseLinear(
        (0.0, 5.0, 8.0, 18.0, 25.0),
        (0.0, Fg_N, Fg_N, Fg_N, Fg_N),
        (0.0, 0.0, 0.0, Fp_N, Fp_N),
        name="traction",
    )


def step(
    channel: str, size_N: float, at_s: float = 1.0, duration_s: float = 5.0, other_N: float = 0.0
) -> PiecewiseLinear:
    """A step of ``size_N`` on ``channel`` at ``at_s`` (1 ms edge), the other held.

    Parameters
    ----------
    channel : {"Fg", "Fp"}
    size_N : float
    at_s, duration_s : float
        The step's time and the profile's length, s.
    other_N : float
        The other channel's constant target, N.

    Returns
    -------
    PiecewiseLinear

    Raises
    ------
    ValueError
        An unknown channel.
    """
    if channel not in ("Fg", "Fp"):
        raise ValueError(f"step channel {channel!r}; must be 'Fg' or 'Fp'")
    times = (0.0, at_s, at_s + 1e-3, duration_s)
    wave = (0.0, 0.0, size_N, size_N)
    other = (other_N,) * 4
    fg, fp = (wave, other) if channel == "Fg" else (other, wave)
    return PiecewiseLinear(times, fg, fp, name=f"step-{channel}")


PROFILES = {
    "traction": traction_profile,
    "step-grasp": lambda: step("Fg", 0.35),
    "step-pull": lambda: step("Fp", 1.0, other_N=0.2),
}


def make_profile(name: str) -> Reference:
    """A named reference profile.

    Parameters
    ----------
    name : str
        One of :data:`PROFILES` (``traction``, ``step-grasp``, ``step-pull``).

    Returns
    -------
    Reference

    Raises
    ------
    ValueError
        An unknown name.
    """
    try:
        return PROFILES[name]()
    except KeyError:
        raise ValueError(f"unknown profile {name!r}; known: {sorted(PROFILES)}") from None


#: the largest target a profile may ask, N: the gauge's range (a larger one is a typo)
MAX_TARGET_N = 20.0


def check_targets(Fg_N, Fp_N) -> None:
    """Targets a forceps can be asked for: F_g* in [0, 20] N (a grasp cannot pull the jaws
    apart), F_p* in [-20, 20] N (negative: pushing, as the resection's touch does); a
    ``ValueError`` naming the first that is not."""
    for name, values, lo in (("Fg_N", Fg_N, 0.0), ("Fp_N", Fp_N, -MAX_TARGET_N)):
        for v in values:
            if not (math.isfinite(v) and lo <= v <= MAX_TARGET_N):
                raise ValueError(f"{name} target {v!r} is outside [{lo:g}, {MAX_TARGET_N:g}] N")


def from_dict(data: dict) -> Reference:
    """A reference from its :meth:`Reference.describe` (a run's ``meta.json``), so a run can be
    repeated: ``PiecewiseLinear``, ``Sinusoid`` and ``Scaled`` round-trip exactly."""
    if not isinstance(data, dict) or "type" not in data:
        raise ValueError(f"reference {data!r}: expected a table with a 'type'")
    d = {k: v for k, v in data.items() if k != "type"}
    kind = data["type"]
    if kind == "PiecewiseLinear":
        return PiecewiseLinear(
            tuple(map(float, d["times_s"])),
            tuple(map(float, d["Fg_N"])),
            tuple(map(float, d["Fp_N"])),
            name=str(d.get("name", "piecewise")),
        )
    if kind == "Sinusoid":
        return Sinusoid(**d)
    if kind == "Scaled":
        return Scaled(from_dict(d["inner"]), Fp_scale=d["Fp_scale"], Fg_scale=d["Fg_scale"])
    raise ValueError(f"reference type {kind!r} cannot be rebuilt from a description")


def from_csv(path) -> PiecewiseLinear:
    """A target profile from a CSV file with the header ``t_s,Fg_N,Fp_N``.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    PiecewiseLinear
        The rows as knots: linear between them, held after the last.

    Raises
    ------
    ValueError
        The file unreadable, a header or a number missing, times not increasing: one line.
    """
    import csv
    import io
    from pathlib import Path

    from traction.settings import read_bounded

    p = Path(path)
    try:
        text = read_bounded(p, "the reference CSV").decode("utf-8-sig")  # a BOM too
        rows = list(csv.reader(io.StringIO(text, newline=""), skipinitialspace=True))
    except OSError as exc:
        raise ValueError(f"{p}: cannot read the reference CSV: {exc}") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"{p}: not a CSV text file ({exc})") from None
    need = ["t_s", "Fg_N", "Fp_N"]
    rows = [r for r in rows if r]
    if len(rows) < 2 or [h.strip() for h in rows[0]] != need:
        raise ValueError(f"{p}: a reference CSV needs the header {','.join(need)} and rows")
    for i, r in enumerate(rows[1:], start=2):
        if len(r) != 3:
            raise ValueError(f"{p}: line {i} has {len(r)} fields, the header 3")
    try:
        cols = [tuple(float(r[k]) for r in rows[1:]) for k in range(3)]
    except ValueError as exc:
        raise ValueError(f"{p}: not a number in the reference CSV ({exc})") from None
    try:
        check_targets(cols[1], cols[2])
        return PiecewiseLinear(*cols, name=p.stem)
    except ValueError as exc:
        raise ValueError(f"{p}: {exc}") from None


def _interp(x: float, xp: tuple[float, ...], fp: tuple[float, ...]) -> float:
    """``float(np.interp(x, xp, fp))`` for one point (numpy's rule, its operations in the
    same order: held beyond the ends, the knot's own value on a knot)."""
    x = float(x)
    if x != x:  # numpy's answer for NaN depends on its search: ask it
        return float(np.interp(x, xp, fp))
    if x >= xp[-1]:
        return float(fp[-1])
    if x < xp[0]:
        return float(fp[0])
    j = bisect.bisect_right(xp, x) - 1
    if xp[j] == x:
        return float(fp[j])
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    y = slope * (x - xp[j]) + fp[j]
    if y != y:  # numpy's fallback for an infinite slope
        y = slope * (x - xp[j + 1]) + fp[j + 1]
        if y != y and fp[j] == fp[j + 1]:
            y = fp[j]
    return float(y)
