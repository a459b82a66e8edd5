"""Tissue laws as CasADi expressions: Kelvin-Voigt and a strain-stiffening viscoelastic law.

A law maps the jaw displacement ``d`` (mm, relative to the tissue's rest; positive pulls) and
its rate ``v`` (mm/s) to the pulling force F_p (N). Each law is a small object with named
parameters; :meth:`TissueLaw.function` gives ``F, dF/dd, dF/dv`` as one CasADi Function, which
both the controller's model and the simulated plant call: one definition, two users.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import casadi as ca


@dataclasses.dataclass(frozen=True)
class TissueLaw:
    name: str
    param_names: tuple[str, ...]

    def force(self, d, v, p):  # pragma: no cover - abstract
        """Symbolic F(d, v; p): the definition."""
        raise NotImplementedError

    def numeric(self, d: float, v: float, p) -> tuple[float, float, float]:  # pragma: no cover
        """(F, dF/dd, dF/dv) in plain floats for the plant's 1 kHz inner loop.

        A CasADi call from Python costs ~30 us, too slow for a Newton solve at every 1 ms
        step; this twin of :meth:`force` is pinned to it by ``tests/model/test_tissue.py``.
        """
        raise NotImplementedError

    @functools.cached_property
    def function(self) -> ca.Function:
        d, v = ca.SX.sym("d"), ca.SX.sym("v")
        p = ca.SX.sym("p", len(self.param_names))
        F = self.force(d, v, p)
        return ca.Function(
            f"tissue_{self.name}",
            [d, v, p],
            [F, ca.jacobian(F, d), ca.jacobian(F, v)],
            ["d", "v", "p"],
            ["F", "dF_dd", "dF_dv"],
        )


@dataclasses.dataclass(frozen=True)
class KelvinVoigt(TissueLaw):
    """F = k_t d + c_t v (paper eq. 5). Parameters ``(kt_N_per_mm, ct_N_s_per_mm)``."""

    name: str = "kelvin_voigt"
    param_names: tuple[str, ...] = ("kt_N_per_mm", "ct_N_s_per_mm")

    def force(self, d, v, p):
        return p[0] * d + p[1] * v

    def numeric(self, d: float, v: float, p) -> tuple[float, float, float]:
        return p[0] * d + p[1] * v, p[0], p[1]


@dataclasses.dataclass(frozen=True)
class StrainStiffening(TissueLaw):
    """Exponential (Fung-type) elastic part plus a damper.

    F = k0 (exp(b d) - 1) / b + c_t v for d >= 0 (tension stiffens: tangent k0 exp(b d)),
    F = k0 d + c_t v for d < 0 (compression, linear). The tangent stiffness at d = 0 is k0,
    so for small strains this is the Kelvin-Voigt law with k_t = k0. Requires b > 0.
    Parameters ``(k0_N_per_mm, b_per_mm, ct_N_s_per_mm)``.
    """

    name: str = "strain_stiffening"
    param_names: tuple[str, ...] = ("k0_N_per_mm", "b_per_mm", "ct_N_s_per_mm")

    def force(self, d, v, p):
        k0, b, c = p[0], p[1], p[2]
        elastic = ca.if_else(d >= 0, k0 * (ca.exp(b * d) - 1) / b, k0 * d)
        return elastic + c * v

    def numeric(self, d: float, v: float, p) -> tuple[float, float, float]:
        k0, b, c = p[0], p[1], p[2]
        if d >= 0:
            return k0 * math.expm1(b * d) / b + c * v, k0 * math.exp(b * d), c
        return k0 * d + c * v, k0, c


LAWS: dict[str, TissueLaw] = {
    "kelvin_voigt": KelvinVoigt(),
    "strain_stiffening": StrainStiffening(),
}


def get_law(name: str) -> TissueLaw:
    try:
        return LAWS[name]
    except KeyError:
        raise ValueError(f"unknown tissue law {name!r}; known: {sorted(LAWS)}") from None
