"""Jaw linkage: alpha(theta), the grasp ratio G(theta), the PID's gain schedule f(theta).

Symbolic (CasADi) expressions are the definitions; numeric helpers evaluate them.
Angles are radians inside these expressions and degrees at the interfaces.
"""

from __future__ import annotations

import functools

import casadi as ca

from traction.model.params import ModelParams


def alpha_expr(theta, alpha0):
    """Link angle: alpha = alpha0 + theta (SPEC, eq. 3)."""
    return alpha0 + theta


def grasp_ratio_expr(theta, alpha0, l2, l3):
    """G(theta) = l2 sin(alpha) / (2 l3): F_g = G F_d (paper eq. 3)."""
    return l2 * ca.sin(alpha_expr(theta, alpha0)) / (2 * l3)


def gain_schedule_expr(theta, alpha0):
    """The PID's gain schedule f(theta) = sin(alpha0) / sin(theta/2 + alpha0) (paper eq. 12)."""
    return ca.sin(alpha0) / ca.sin(theta / 2 + alpha0)


def linkage_span_expr(theta, alpha0, l1, l2):
    """Distance l_{1,2} between the free ends of links l1 and l2 meeting at angle alpha.

    Law of cosines: l12^2 = l1^2 + l2^2 - 2 l1 l2 cos(alpha). Its change with theta is the
    cable travel that opens or closes the jaws.
    """
    a = alpha_expr(theta, alpha0)
    return ca.sqrt(l1**2 + l2**2 - 2 * l1 * l2 * ca.cos(a))


@functools.cache
def geometry_function() -> ca.Function:
    """``geometry(theta, alpha0, l1, l2, l3) -> (alpha, G, f, l12)``, radians and mm."""
    th, a0, l1, l2, l3 = (ca.SX.sym(n) for n in ("theta", "alpha0", "l1", "l2", "l3"))
    return ca.Function(
        "geometry",
        [th, a0, l1, l2, l3],
        [
            alpha_expr(th, a0),
            grasp_ratio_expr(th, a0, l2, l3),
            gain_schedule_expr(th, a0),
            linkage_span_expr(th, a0, l1, l2),
        ],
        ["theta", "alpha0", "l1", "l2", "l3"],
        ["alpha", "G", "f", "l12"],
    )


def _eval(params: ModelParams, theta_deg: float | None):
    import math

    th = math.radians(params.theta_deg if theta_deg is None else theta_deg)
    out = geometry_function()(th, params.alpha0_rad, params.l1_mm, params.l2_mm, params.l3_mm)
    return [float(v) for v in out]


def grasp_ratio(params: ModelParams, theta_deg: float | None = None) -> float:
    """G at ``theta_deg`` (default: the params' theta)."""
    return _eval(params, theta_deg)[1]


def gain_schedule(params: ModelParams, theta_deg: float | None = None) -> float:
    """f(theta) of the paper's Mode I PID."""
    return _eval(params, theta_deg)[2]


def linkage_span(params: ModelParams, theta_deg: float | None = None) -> float:
    """l_{1,2}(theta) in mm."""
    return _eval(params, theta_deg)[3]
