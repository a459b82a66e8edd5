"""The simulated plant's internal steps, compiled: the engine ``"compiled"`` of
:class:`~traction.plant.sim.simulated.SimulatedPlant`.

``csrc/plant_step.c`` is the C twin of :mod:`traction.plant.sim.simulated`'s mechanics and of the
resection's bridge (:mod:`traction.plant.sim.bridge`), the readable references, kept and tested
against it; the tissue law in it is CasADi's generated C of
:mod:`traction.model.tissue`. The library is built once per machine with the system C
compiler into a cache folder named by the fingerprint of its sources
(:func:`traction.buildcache.cache_dir`) and loaded with ctypes.

One call advances one control period. The Python plant keeps the events, the sensors and
the random numbers: where a period would raise an event (a travel limit, the grasp breaking,
splitting or slipping) or a solve does not converge, the C call changes nothing and the
period is run again by the Python reference, so events and errors are the reference's own.
"""

from __future__ import annotations

import ctypes
import math
from importlib import resources
from pathlib import Path

from traction.buildcache import BuildError, build_library, load_once

LIBRARY = "libtraction_plant.so"
CFLAGS = "-O2 -fPIC -shared -std=c99"
#: the engines a SimulatedPlant accepts; ``auto``: compiled where a C compiler is, else python
ENGINES = ("auto", "compiled", "python")
#: parameter and state layouts (``csrc/plant_step.c``'s P_* and S_*)
P_NAMES = (
    "h lag l_tau l_amax l_tmin l_tmax l_backlash u_tau u_amax u_tmin u_tmax u_backlash "
    "sheath k1 e Fc hyst ks n c H kh series kc jaw gap kr law tp0 tp1 tp2 am bm G gauge_a "
    "break split slip_F0 slip_mu intact attached u1 u2 "
    "bridge held cut_off cutting cut_t0 cut_w0 cut_depth cut_sign cut_T scissors collapse_w "
    "hold_Fg gap_mm eps sf strength strength_exp split_base relax_a relax_b k0"
).split()
S_NAMES = (
    "l_pos l_vel l_lim l_out u_pos u_vel u_lim u_out "
    "x Fprox h_spring Fd_filt ts p Fm Fd Fp Fs Fg contact w"
).split()
P = {n: i for i, n in enumerate(P_NAMES)}
OK, EVENT, NO_CONVERGENCE = 0, 1, 2


class EngineUnavailable(BuildError):
    """The compiled engine cannot be built or loaded here (no C compiler, a failed build)."""


def _sources() -> dict[str, str]:
    import casadi as ca

    from traction.model.tissue import LAWS

    cg = ca.CodeGenerator("traction_tissue.c", {"with_header": False})
    for law in LAWS.values():
        cg.add(law.function)
    step = (resources.files("traction.plant.sim") / "csrc" / "plant_step.c").read_text()
    return {"plant_step.c": step, "traction_tissue.c": cg.dump()}


def _build() -> Path:
    """The library's path in the cache (built if missing or damaged)."""
    return build_library(
        "plant", LIBRARY, _sources(), CFLAGS, EngineUnavailable, "the plant's step"
    )


_loaded: dict[str, object] = {}


def library():
    """The loaded library (built on first use); :class:`EngineUnavailable` if it cannot be."""
    return load_once(_loaded, _load, EngineUnavailable)


def _load():
    # PyDLL: the call keeps the GIL. A step of a few us gains nothing from letting it go,
    # and another thread (the log's writer, a serial reader) that takes it then holds the
    # loop up when the call returns
    lib = ctypes.PyDLL(str(_build()))
    np_, ns = ctypes.c_int(), ctypes.c_int()
    lib.traction_plant_sizes(ctypes.byref(np_), ctypes.byref(ns))
    if (np_.value, ns.value) != (len(P_NAMES), len(S_NAMES)):
        raise EngineUnavailable(
            f"the plant library's layout ({np_.value}, {ns.value}) is not this "
            f"module's ({len(P_NAMES)}, {len(S_NAMES)})"
        )
    fn = lib.traction_plant_advance
    fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
    fn.argtypes += [ctypes.c_void_p, ctypes.c_void_p]
    fn.restype = ctypes.c_int
    return lib


class CompiledStep:
    """One plant's buffers for the C step; :meth:`advance` runs a period or declines."""

    def __init__(self, substeps: int) -> None:
        self._fn = library().traction_plant_advance
        self.p = (ctypes.c_double * len(P_NAMES))()
        self.s = (ctypes.c_double * len(S_NAMES))()
        self.ts = (ctypes.c_double * substeps)()
        self.iters = ctypes.c_int(0)
        self._args = (
            ctypes.addressof(self.p),
            ctypes.addressof(self.s),
            substeps,
            ctypes.addressof(self.ts),
            ctypes.addressof(self.iters),
        )

    def set_constants(self, plant) -> None:
        """The parameters fixed for a run (drivers, spring, cable, jaws' return, sheath)."""
        s = plant.settings
        d = s.departures
        p = self.p
        p[P["h"]] = plant._h
        p[P["lag"]] = float(d.driver_lag)
        for drv, pre in zip(plant._drivers, ("l_", "u_"), strict=True):
            c = drv.cfg
            p[P[pre + "tau"]] = c.tau_s
            p[P[pre + "amax"]] = c.a_max_mm_s2
            p[P[pre + "tmin"]] = c.travel_min_mm
            p[P[pre + "tmax"]] = c.travel_max_mm
            p[P[pre + "backlash"]] = drv.backlash_mm
        p[P["sheath"]] = float(d.sheath_friction)
        p[P["k1"]] = d.sheath_k_N_per_mm
        p[P["e"]] = math.exp(d.sheath_mu_theta)
        p[P["Fc"]] = d.sheath_coulomb_N
        p[P["hyst"]] = float(d.spring_hysteresis)
        p[P["ks"]] = plant._ks
        p[P["n"]] = plant._spring_n
        p[P["c"]] = 0.75 * d.spring_fit_range_mm
        p[P["H"]] = d.spring_hyst_N
        p[P["kh"]] = d.spring_hyst_k_N_per_mm
        p[P["series"]] = float(d.series_compliance)
        p[P["kc"]] = d.cable_k_N_per_mm
        p[P["jaw"]] = float(d.jaw_travel)
        p[P["law"]] = 1.0 if plant._law.name == "strain_stiffening" else 0.0
        p[P["G"]] = plant._G
        p[P["gauge_a"]] = plant._gauge_a

    def advance(self, plant) -> bool:
        """Run one period of ``plant`` in C; False (nothing changed) where the Python
        reference must run it (an event, a solve that did not converge)."""
        p, s = self.p, self.s
        gap, kr = plant._jaw()
        p[P["gap"]] = gap
        p[P["kr"]] = kr
        tp = plant._tissue_params()
        p[P["tp0"]] = tp[0]
        p[P["tp1"]] = tp[1]
        p[P["tp2"]] = tp[2] if len(tp) > 2 else 0.0
        p[P["am"]], p[P["bm"]] = plant._relax_coeffs()
        lim = plant._grip_limits()
        p[P["break"]] = lim.break_Fg_N
        p[P["split"]] = lim.split_Fp_N
        p[P["slip_F0"]] = lim.slip_F0_N
        p[P["slip_mu"]] = lim.slip_mu
        p[P["intact"]] = float(plant._tissue_state == "intact")
        p[P["attached"]] = float(plant._attached)
        p[P["u1"]], p[P["u2"]] = plant._applied
        lo, up = plant._drivers
        s[0], s[1], s[2], s[3] = lo.pos, lo.vel, lo.at_limit, lo.out
        s[4], s[5], s[6], s[7] = up.pos, up.vel, up.at_limit, up.out
        s[8], s[9], s[10], s[11] = plant._x, plant._Fprox, plant._h_spring, plant._Fd_filt
        s[12], s[13], s[14], s[15] = plant._ts, plant._p, plant._Fm, plant._Fd
        s[16], s[17], s[18], s[19] = plant._Fp, plant._Fs, plant._Fg, float(plant._contact)
        s[20] = plant._compiled_inputs(p)  # the bridge's, or nothing (and w = 1)
        self.ts_start = plant._ts
        if self._fn(*self._args) != OK:
            return False
        lo.pos, lo.vel, lo.at_limit, lo.out = s[0], s[1], int(s[2]), s[3]
        up.pos, up.vel, up.at_limit, up.out = s[4], s[5], int(s[6]), s[7]
        plant._x, plant._Fprox, plant._h_spring, plant._Fd_filt = s[8], s[9], s[10], s[11]
        plant._ts, plant._p, plant._Fm, plant._Fd = s[12], s[13], s[14], s[15]
        plant._Fp, plant._Fs, plant._Fg, plant._contact = s[16], s[17], s[18], s[19] != 0.0
        plant._compiled_outputs(s[20])
        if self.iters.value > plant.stats["newton_iterations_max"]:
            plant.stats["newton_iterations_max"] = self.iters.value
        return True
