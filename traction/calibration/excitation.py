"""The calibration's scripted excitation: what the rig does to the instrument, on any plant.

The rig is the paper's bench: the jaws grasp a pressure sensor (F_g^r) tied by an elastic to a
pull gauge (F_p^r). The script, each segment a small loop on the rig's reference sensors so it
stays within the instrument's limits whatever its calibration (the project's design):

1. ``tare``: 1 s still, jaws open and unloaded: the camera's and the gauge's zero;
2. ``close``: the upper driver closes the jaws until the pressure sensor reads ``Fg_touch_N``;
3. ``grasp_up`` / ``grasp_down`` twice: the upper driver squeezes to ``Fg_high_N`` (or the
   spring's ``Fs_max_N``) and lets go to ``Fg_low_N``: the spring's curve, the sheath's friction
   both ways, the upper driver's play at each reversal;
4. ``grasp_mid``: back up to ``Fg_mid_N``;
5. ``pull_up`` / ``pull_down`` twice, upper driver still: the lower driver pulls the elastic to
   ``Fp_high_N`` and back to ``Fp_low_N``: the pull, the coupling, the lower driver's play;
6. ``release``: both drivers back to their start; 7. ``tare_end``: 1 s still (the drift).

Every segment has a time limit; a segment that does not reach its goal in it means the plant
cannot be excited within its limits, an :class:`ExcitationError` naming the segment. The
whole script takes at most ``max_time_s`` of plant time (60 s by default).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from traction.contracts import Command, Measurement, Plant
from traction.settings import param, validate

#: the recorded columns, one row per control period
COLUMNS = (
    "time_s",
    "Fd_N",
    "dl_mm",
    "du_mm",
    "Fg_ref_N",
    "Fp_ref_N",
    "ts_mm",
    "cam_time_s",
    "cam_frame_id",
    "segment",
)


class ExcitationError(RuntimeError):
    """The plant could not be excited as the script asks (one line, naming the segment)."""


@dataclasses.dataclass(frozen=True)
class ExcitationSettings:
    """The scripted excitation's goals and speeds."""

    tare_s: float = param(1.0, lo=0.2, hi=10.0, unit="s")
    v_close_mm_s: float = param(0.4, lo=0.01, hi=5.0, unit="mm/s")
    v_grasp_mm_s: float = param(0.25, lo=0.01, hi=5.0, unit="mm/s")
    v_pull_mm_s: float = param(1.2, lo=0.01, hi=10.0, unit="mm/s")
    Fg_touch_N: float = param(0.02, lo=0.0, lo_open=True, unit="N")
    Fg_low_N: float = param(0.04, lo=0.0, lo_open=True, unit="N")
    Fg_high_N: float = param(0.45, lo=0.0, lo_open=True, unit="N")
    Fg_mid_N: float = param(0.22, lo=0.0, lo_open=True, unit="N")
    Fs_max_N: float = param(4.0, lo=0.0, lo_open=True, unit="N", doc="spring load cap (camera)")
    ks_guess_N_per_mm: float = param(2.5, lo=0.0, lo_open=True, unit="N/mm")
    Fp_low_N: float = param(0.1, lo=0.0, unit="N")
    Fp_high_N: float = param(1.8, lo=0.0, lo_open=True, unit="N")
    Fg_ceiling_N: float = param(0.55, lo=0.0, lo_open=True, unit="N", doc="abort above")
    loops: int = param(2, lo=1, hi=5)
    segment_timeout_s: float = param(15.0, lo=1.0, unit="s")
    max_time_s: float = param(60.0, lo=5.0, hi=600.0, unit="s")

    def __post_init__(self) -> None:
        validate(self)


@dataclasses.dataclass
class Recording:
    """The excitation's samples (one row per period, :data:`COLUMNS`) and its segments."""

    data: dict[str, np.ndarray]
    segments: list[tuple[str, float, float]]  # (name, start, end) in plant time
    period_s: float

    @property
    def duration_s(self) -> float:
        return float(self.data["time_s"][-1] - self.data["time_s"][0])

    def mask(self, *names: str) -> np.ndarray:
        seg = self.data["segment"]
        return np.isin(seg, [i for i, (n, _, _) in enumerate(self.segments) if n in names])


def _finite(*v: float) -> bool:
    return all(math.isfinite(x) for x in v)


def run_excitation(
    plant: Plant, settings: ExcitationSettings | None = None, seed: int | None = None
) -> Recording:
    """Drive ``plant`` through the script and record it.

    Parameters
    ----------
    plant : Plant
        Any plant with the rig's reference sensors (simulated bench, serial device, emulator).
    settings : ExcitationSettings, optional
    seed : int, optional
        Passed to ``plant.reset``.

    Returns
    -------
    Recording

    Raises
    ------
    ExcitationError
        No reference sensors, a segment that cannot reach its goal within its time limit, a
        force beyond the rig's ceiling, or the script over ``max_time_s``.
    """
    s = settings or ExcitationSettings()
    rows: list[tuple] = []
    segments: list[tuple[str, float, float]] = []
    m = plant.reset(seed)
    if not _finite(m.Fg_ref_N, m.Fp_ref_N):
        raise ExcitationError(
            "calibration needs the rig's reference sensors (F_g^r, F_p^r): this plant has none "
            "(use the bench preset, or a device on the calibration rig)"
        )
    t0 = m.time_s
    seq = [0]
    start = {"dl": m.dl_mm, "du": m.du_mm}

    def step(u1: float, u2: float, seg: int) -> Measurement:
        nonlocal m
        seq[0] += 1
        plant.write(Command(u1, u2, seq[0]))
        m = plant.read()
        rows.append(
            (
                m.time_s,
                m.Fd_N,
                m.dl_mm,
                m.du_mm,
                m.Fg_ref_N,
                m.Fp_ref_N,
                m.ts_mm,
                m.cam_time_s,
                m.cam_frame_id,
                seg,
            )
        )
        if m.time_s - t0 > s.max_time_s:
            raise ExcitationError(
                f"calibration: the script ran past its {s.max_time_s:g} s of plant time"
            )
        if _finite(m.Fg_ref_N) and m.Fg_ref_N > s.Fg_ceiling_N:
            raise ExcitationError(
                f"calibration: F_g^r {m.Fg_ref_N:.3f} N above the rig's ceiling "
                f"{s.Fg_ceiling_N} N in segment {segments[-1][0]!r}"
            )
        return m

    def segment(name: str, u1: float, u2: float, done, timeout: float | None = None) -> None:
        idx = len(segments)
        t_start = m.time_s
        segments.append((name, t_start, t_start))
        limit = s.segment_timeout_s if timeout is None else timeout
        while not done(m):
            if m.time_s - t_start > limit:
                raise ExcitationError(
                    f"calibration: segment {name!r} did not reach its goal in {limit:g} s "
                    f"(F_g^r {m.Fg_ref_N:.3f} N, F_p^r {m.Fp_ref_N:.3f} N, t_s {m.ts_mm:.3f} mm): "
                    "the plant cannot be excited within its limits"
                )
            step(u1, u2, idx)
        segments[idx] = (name, t_start, m.time_s)

    def hold(name: str, dur: float) -> None:
        t_end = m.time_s + dur - 1e-9
        segment(name, 0.0, 0.0, lambda mm: mm.time_s >= t_end, timeout=dur + 1.0)

    def Fs(mm: Measurement) -> float:
        return s.ks_guess_N_per_mm * mm.ts_mm if math.isfinite(mm.ts_mm) else 0.0

    hold("tare", s.tare_s)
    segment("close", 0.0, s.v_close_mm_s, lambda mm: mm.Fg_ref_N >= s.Fg_touch_N)
    for _ in range(s.loops):
        segment(
            "grasp_up",
            0.0,
            s.v_grasp_mm_s,
            lambda mm: mm.Fg_ref_N >= s.Fg_high_N or Fs(mm) >= s.Fs_max_N,
        )
        segment("grasp_down", 0.0, -s.v_grasp_mm_s, lambda mm: mm.Fg_ref_N <= s.Fg_low_N)
    segment(
        "grasp_mid",
        0.0,
        s.v_grasp_mm_s,
        lambda mm: mm.Fg_ref_N >= s.Fg_mid_N or Fs(mm) >= 0.5 * s.Fs_max_N,
    )
    for _ in range(s.loops):
        segment(
            "pull_up",
            s.v_pull_mm_s,
            0.0,
            lambda mm: mm.Fp_ref_N >= s.Fp_high_N or mm.Fg_ref_N >= 0.9 * s.Fg_ceiling_N,
        )
        segment("pull_down", -s.v_pull_mm_s, 0.0, lambda mm: mm.Fp_ref_N <= s.Fp_low_N)
    segment(
        "release",
        -s.v_pull_mm_s,
        -s.v_close_mm_s,
        lambda mm: mm.dl_mm <= start["dl"] and mm.du_mm <= start["du"],
    )
    # each driver stops at its start; the other goes on
    hold("tare_end", s.tare_s)
    arr = np.array(rows, dtype=float)
    data = {c: arr[:, i] for i, c in enumerate(COLUMNS)}
    data["segment"] = data["segment"].astype(int)
    return Recording(data, segments, plant.period_s)
