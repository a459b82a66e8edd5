"""The resection's truth tissue: a bridge that the scissors' cuts thin out.

:class:`BridgePlant` is the :class:`~traction.plant.sim.simulated.SimulatedPlant` (same drivers,
sensors and grasp events) with a tissue that

* starts ``gap_mm`` ahead of the jaws: until they touch it there is no force; pushing into it
  gives a negative F_p (the touch detection's signal); until the jaws hold it with
  F_g >= ``hold_Fg_N`` it only pushes back, never pulls;
* once held, is the preset's law scaled by the bridge's remaining cross-section w (1 at the
  start) and by a per-seed stiffness factor;
* is thinned by cuts (:meth:`begin_cut`): w falls by the cut's depth evenly over
  ``cut_duration_s`` while the scissors push or pull on it (a half-sine of amplitude
  ``scissors_N``, random sign, on F_p);
* is weaker as it thins: the split limit scales with w ** ``strength_exponent`` and a
  per-seed strength factor; slip (jaw friction) and break (crushing) do not change;
* collapses when w falls to ``collapse_w``: the piece in the jaws is cut off and F_p goes to
  zero (``tissue_state`` ``cut_off``).

Tissue-to-tissue variability per seed: the stiffness and strength factors (log-uniform within
the spreads) and each cut's depth (uniform in [depth_min, depth_max]), drawn from the seed
independently of the sensor noise.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from traction.contracts import Measurement
from traction.plant.sim.settings import PlantSettings, preset
from traction.plant.sim.simulated import SimulatedPlant
from traction.settings import SettingsError, param, to_dict, validate

#: width of the smoothed contact before the grasp (mm): -k eps log(1 + exp(-q / eps))
CONTACT_SMOOTH_MM = 0.01


@dataclasses.dataclass(frozen=True)
class BridgeSettings:
    gap_mm: float = param(0.5, lo=0.0, unit="mm", doc="jaw-to-tissue distance at the start")
    hold_Fg_N: float = param(0.05, lo=0.0, lo_open=True, unit="N", doc="F_g that holds it")
    cut_duration_s: float = param(1.5, lo=0.0, lo_open=True, unit="s")
    scissors_N: float = param(0.03, lo=0.0, unit="N", doc="scissors' push on F_p during a cut")
    depth_min: float = param(0.15, lo=0.0, lo_open=True, hi=1.0, doc="w removed per cut, min")
    depth_max: float = param(0.3, lo=0.0, lo_open=True, hi=1.0)
    collapse_w: float = param(0.08, lo=0.0, hi=1.0, doc="w at which the piece is cut off")
    stiffness_spread: float = param(0.25, lo=0.0, hi=2.0, doc="factor in [1/(1+s), 1+s]")
    strength_spread: float = param(0.15, lo=0.0, hi=2.0)
    strength_exponent: float = param(0.5, lo=0.0, hi=2.0, doc="split limit ~ w ** this")

    def __post_init__(self) -> None:
        validate(self)
        if self.depth_min > self.depth_max:
            raise SettingsError(
                f"BridgeSettings: depth_min = {self.depth_min} exceeds depth_max = {self.depth_max}"
            )


class BridgePlant(SimulatedPlant):
    """See the module docstring. ``settings``: plant settings or a preset name."""

    def __init__(
        self,
        settings: PlantSettings | str = "chicken",
        bridge: BridgeSettings | None = None,
        seed: int = 0,
        engine: str | None = None,
    ) -> None:
        self.bridge = bridge or BridgeSettings()
        settings = settings if not isinstance(settings, str) else preset(settings)
        super().__init__(settings, seed, engine=engine)

    def reset(self, seed: int | None = None) -> Measurement:
        s = seed if seed is not None else self.seed
        rng = np.random.default_rng([int(s), 20260])  # apart from the sensor noise
        b = self.bridge
        self.stiffness_factor = math.exp(rng.uniform(-1, 1) * math.log1p(b.stiffness_spread))
        self.strength_factor = math.exp(rng.uniform(-1, 1) * math.log1p(b.strength_spread))
        self._depths = rng.uniform(b.depth_min, b.depth_max, 64)
        self._signs = rng.choice([-1.0, 1.0], 64)
        self.w = 1.0
        self.cuts = 0
        self.held = False
        self._cut: tuple[float, float, float, float] | None = None  # t0, w0, depth, sign
        self._push = 0.0
        self._limits_w = None
        meas = super().reset(seed)
        return meas

    # ----------------------------------------------------------------- the surgeon's hand
    @property
    def cutting(self) -> bool:
        return self._cut is not None

    @property
    def cut_off(self) -> bool:
        return self._tissue_state == "cut_off"

    def begin_cut(self) -> float:
        """Start a cut now; returns its depth (fraction of the original cross-section)."""
        if self._cut is not None:
            raise RuntimeError("a cut is already in progress")
        if self.cut_off:
            raise RuntimeError("the tissue is already cut off")
        t = self._k * self._h
        depth = float(self._depths[self.cuts % len(self._depths)])
        sign = float(self._signs[self.cuts % len(self._signs)])
        self._cut = (t, self.w, depth, sign)
        self.scissors_push()  # the push reaches the grasp (departures.scissors_grasp)
        self._event("cut_start", f"cut {self.cuts + 1} begins (depth {depth:.2f})", depth=depth)
        return depth

    # ----------------------------------------------------------------- physics hooks
    def _step(self) -> None:
        t = self._k * self._h
        self._push = 0.0
        if self._cut is not None:
            t0, w0, depth, sign = self._cut
            T = self.bridge.cut_duration_s
            frac = min(1.0, (t - t0) / T)
            self.w = max(0.0, w0 - depth * frac)
            self._push = sign * self.bridge.scissors_N * math.sin(math.pi * frac)
            if self.w <= self.bridge.collapse_w and self._attached:  # this cut ends it
                self._tissue_state = "cut_off"
                self._cut = None
                self.cuts += 1
                self._event("cut_off", f"tissue cut off after {self.cuts} cut(s)", w=self.w)
            elif frac >= 1.0:
                self._cut = None
                self.cuts += 1
                self._event("cut_end", f"cut {self.cuts} done: bridge {self.w:.2f}", w=self.w)
        if (
            not self.held
            and self._attached
            and self._Fg >= self.bridge.hold_Fg_N
            and self._p <= -self.bridge.gap_mm + 0.05
        ):
            self.held = True
            self._event("held", f"tissue held at F_g {self._Fg:.3f} N")
        super()._step()

    def _tissue_force(self, p: float, v: float, tp: list[float]) -> tuple[float, float, float]:
        if self.cut_off:
            return 0.0, 0.0, 0.0
        q = p + self.bridge.gap_mm  # > 0: stretched from the surface; < 0: pushed into it
        if not self.held:  # contact only: a smoothed one-sided spring (no kink for Newton)
            k, eps = tp[0] * self.stiffness_factor, CONTACT_SMOOTH_MM
            z = -q / eps
            if z > 0:
                e = math.exp(-z)
                return -k * eps * (z + math.log1p(e)), k / (1.0 + e), 0.0
            e = math.exp(z)
            return -k * eps * math.log1p(e), k * e / (1.0 + e), 0.0
        F, dFd, dFv = self._law.numeric(q, v, tp)
        k = self.w * self.stiffness_factor
        return k * F + self._push, k * dFd, k * dFv

    def _relax_coeffs(self) -> tuple[float, float]:
        """The tissue's relaxation branch acts only on tissue held (and still attached)."""
        if not self.held or self.cut_off:
            self._Fm = 0.0
            return 0.0, 0.0
        a, b = super()._relax_coeffs()
        k = self.w * self.stiffness_factor
        return a, b * k

    def _grip_limits(self):
        if self._limits_w != self.w:  # rebuilt only when the bridge changed
            t = self.settings.tissue
            scale = self.strength_factor * max(self.w, 1e-9) ** self.bridge.strength_exponent
            self._limits = dataclasses.replace(t, split_Fp_N=t.split_Fp_N * scale)
            self._limits_w = self.w
        return self._limits

    def _compiled_inputs(self, p) -> float:
        """The bridge's inputs of the compiled step (``csrc/plant_step.c`` mirrors
        :meth:`_step`, :meth:`_tissue_force`, :meth:`_relax_coeffs`, :meth:`_grip_limits`)."""
        from traction.plant.sim.compiled import P

        b = self.bridge
        p[P["bridge"]] = 1.0
        p[P["held"]] = float(self.held)
        p[P["cut_off"]] = float(self.cut_off)
        p[P["cutting"]] = float(self._cut is not None)
        if self._cut is not None:
            p[P["cut_t0"]], p[P["cut_w0"]], p[P["cut_depth"]], p[P["cut_sign"]] = self._cut
        p[P["cut_T"]] = b.cut_duration_s
        p[P["scissors"]] = b.scissors_N
        p[P["collapse_w"]] = b.collapse_w
        p[P["hold_Fg"]] = b.hold_Fg_N
        p[P["gap_mm"]] = b.gap_mm
        p[P["eps"]] = CONTACT_SMOOTH_MM
        p[P["sf"]] = self.stiffness_factor
        p[P["strength"]] = self.strength_factor
        p[P["strength_exp"]] = b.strength_exponent
        p[P["split_base"]] = self.settings.tissue.split_Fp_N
        p[P["relax_a"]], p[P["relax_b"]] = SimulatedPlant._relax_coeffs(self)
        p[P["k0"]] = float(self._k)
        return self.w

    def _compiled_outputs(self, w: float) -> None:
        self.w = w

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d.update(
            plant="BridgePlant",
            bridge=to_dict(self.bridge),
            stiffness_factor=self.stiffness_factor,
            strength_factor=self.strength_factor,
        )
        return d


BridgePlant._PHYSICS_BASE = BridgePlant  # its physics is in the compiled step too
