"""Generated, compiled C for the whole MPC step, and its loader.

``generate(settings, out_dir)`` writes, into ``out_dir``:

* ``tm_data.c/h``: CasADi's ``CodeGenerator`` output for the three Functions of
  :class:`traction.mpc.symbolic.SymbolicQP` (model forces, QP matrices, QP vectors);
* ``qp_dual.c``: the dense dual active-set QP solver (Goldfarb-Idnani), libm only;
* ``step.c`` and ``traction_mpc_config.h``: one exported call, ``traction_mpc_step(in, out)``,
  that runs the disturbance filter, rebuilds the QP matrices only when the parameters or the
  output weights changed (every step for a nonlinear tissue law), builds the vectors, solves
  and returns the first move; and ``traction_mpc_cycle``, the step with the MPC's Python
  around it in C (the reference's preview for knots, the governor, the first move's check);
* ``libtraction_mpc.so``, compiled with the system C compiler (``$CC``, default ``cc``);
* ``manifest.json``: the settings it was built for, the fingerprint (SHA-256 of the CasADi
  graphs, which hold every constant, the C sources and the compiler flags), the compiler and
  its version, and the library's SHA-256.

No network at any step: the sources are in the package, and only the C compiler runs.

**Route** (measured, see ``benchmarks/solvers.py``): CasADi generates the QP data from the
symbolic model; the QP itself is solved by a dense dual active-set method on the condensed
form (47 variables at N = 20). CasADi's generatable ``qrqp`` refactors a sparse QR of the
whole KKT matrix every iteration (about 9 ms per step condensed, 1.9 ms sparse, here), and
OSQP's own generated solver needs about 50 ADMM iterations on the sparse form (about 270 us
in C), so neither meets a 50 us step.

What is compile-time (in the fingerprint): horizon, prediction interval (not the loop
period), move and input weights, slack penalties, force and distance limits, tissue law,
actuator lag, solver tolerance. What is run-time (an input): the model parameters (geometry
and tissue), the output weights (they change with the mode), the disturbance gain, the input
and move bounds.

``GeneratedStep.load(out_dir, settings)`` refuses, with a message naming what differs, a
library built for other compile-time settings, from other sources, or altered since, or one
that does not export the step's calls (:class:`CodegenError` every time); it never falls back
silently. These checks catch stale and mismatched builds, not tampering: whoever can write the
library can also write its manifest, and a shared library's constructors run when it is loaded,
before any check of what it exports.

Input layout (doubles): p, x0, u_prev, y_meas, d_prev, first, L,
refs (N x 2), u_bounds (N x 2), du_bounds (N x 2), dp_origins (2), Qw (2). Output: u (2),
status, iterations, d (2), y_hat (2), Y_pred (N x 2), z (2N + 7). The library keeps one cache
of the QP matrices (keyed by the parameters and weights): one thread at a time.
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import json
import os
import shlex
import shutil
import subprocess
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from traction._version import __version__
from traction.buildcache import BuildError
from traction.model.statespace import TractionModel
from traction.model.tissue import KelvinVoigt, get_law
from traction.mpc.qp import NS
from traction.mpc.symbolic import QPConstants, SymbolicQP

LIBRARY = "libtraction_mpc.so"
MANIFEST = "manifest.json"
DEFAULT_CFLAGS = "-O3 -fPIC -shared -std=c99"
#: constraint violation tolerance of the C solver, in units of each row's norm
QP_TOL = 1e-9
QP_MAX_ITER = 500
#: MPCSettings fields fixed when the code is generated
COMPILE_TIME = (
    "horizon",
    "dt_pred_s",
    "r_du1",
    "r_du2",
    "w_u",
    "rho1",
    "rho2",
    "Fg_max_N",
    "Fp_max_N",
    "Fs_min_N",
    "Fs_max_N",
    "dp_inc_max_mm",
    "dp_tot_max_mm",
    "tissue_law",
    "actuator_tau_s",
)
#: the library's exported calls (``step.c``); a library without one of them is refused
SYMBOLS = (
    "traction_mpc_hash",
    "traction_mpc_sizes",
    "traction_mpc_step",
    "traction_mpc_reset",
    "traction_mpc_cycle",
)

STATUS_TEXT = {
    0: "solved",
    1: "iteration limit",
    2: "infeasible",
    3: "Hessian not positive definite",
    4: "non-finite data",
}


class CodegenError(BuildError):
    """Generating, compiling or loading the C step failed, or the library does not match."""


def constants(settings) -> QPConstants:
    s = settings
    return QPConstants(
        N=s.horizon,
        dt_pred_s=s.dt_pred_s,
        R=(s.r_du1, s.r_du2),
        W=(s.w_u, s.w_u),
        rho1=s.rho1,
        rho2=s.rho2,
        Fg_max_N=s.Fg_max_N,
        Fp_max_N=s.Fp_max_N,
        Fs_min_N=s.Fs_min_N,
        Fs_max_N=s.Fs_max_N,
        dp_inc_max_mm=s.dp_inc_max_mm,
        dp_tot_max_mm=s.dp_tot_max_mm,
    )


def symbolic(settings) -> SymbolicQP:
    model = TractionModel(get_law(settings.tissue_law), settings.actuator_tau_s or None)
    return SymbolicQP(model, constants(settings))


def _sources() -> dict[str, str]:
    pkg = resources.files("traction.mpc") / "csrc"
    return {name: (pkg / name).read_text() for name in ("qp_dual.c", "step.c")}


def _compiler() -> list[str]:
    cc = shlex.split(os.environ.get("CC", "cc"))
    if shutil.which(cc[0]) is None:
        raise CodegenError(f"no C compiler: {cc[0]!r} not found (install gcc or clang, or set CC)")
    return cc


def fingerprint(settings, cflags: str = DEFAULT_CFLAGS) -> str:
    """SHA-256 of everything the library's behaviour depends on at compile time."""
    h = hashlib.sha256()
    h.update(symbolic(settings).fingerprint().encode())
    for name, text in sorted(_sources().items()):
        h.update(name.encode() + b"\0" + text.encode())
    h.update(f"tol={QP_TOL!r} max_iter={QP_MAX_ITER} cflags={cflags}".encode())
    return h.hexdigest()


def _compile_time_settings(settings) -> dict:
    return {k: getattr(settings, k) for k in COMPILE_TIME}


def generate(settings, out_dir: str | Path, cflags: str = DEFAULT_CFLAGS) -> dict:
    """Write the C sources, compile the library, write the manifest; returns the manifest."""
    out = Path(out_dir).resolve()  # the compiler runs in ``out``: no relative paths
    out.mkdir(parents=True, exist_ok=True)
    sym = symbolic(settings)
    fp = fingerprint(settings, cflags)
    cg = ca.CodeGenerator("tm_data.c", {"with_header": True})
    for f in sym.functions():
        cg.add(f)
    cg.generate(str(out) + os.sep)
    fns = sym.functions()
    sizes = {
        "TM_SZ_ARG": max(f.sz_arg() for f in fns),
        "TM_SZ_RES": max(f.sz_res() for f in fns),
        "TM_SZ_IW": max(f.sz_iw() for f in fns) + 1,
        "TM_SZ_W": max(f.sz_w() for f in fns) + 1,
    }
    config = {
        "TM_N": sym.N,
        "TM_NX": sym.nx,
        "TM_NP": sym.np,
        "TM_NZ": sym.nz,
        "TM_NROWS": sym.nrows,
        "TM_NS": NS,
        "TM_LINEAR": int(isinstance(sym.model.law, KelvinVoigt)),
        "TM_TOL": repr(QP_TOL),
        "TM_MAX_ITER": QP_MAX_ITER,
        **sizes,
    }
    lines = ["/* generated by traction codegen: do not edit */", "#pragma once"]
    lines += [f"#define {k} {v}" for k, v in config.items()]
    lines.append(f'#define TM_HASH "{fp}"')
    (out / "traction_mpc_config.h").write_text("\n".join(lines) + "\n")
    for name, text in _sources().items():
        (out / name).write_text(text)
    cc = _compiler()
    lib = out / LIBRARY
    tmp = out / (LIBRARY + ".tmp")
    cmd = [*cc, *shlex.split(cflags), "-o", str(tmp), "step.c", "tm_data.c", "-lm"]
    try:
        proc = subprocess.run(cmd, cwd=out, capture_output=True, text=True, timeout=600)
    except subprocess.TimeoutExpired as exc:
        raise CodegenError(f"compiler timed out: {' '.join(cmd)}") from exc
    if proc.returncode != 0:
        raise CodegenError(f"compilation failed ({' '.join(cmd)}):\n{proc.stderr[-4000:]}")
    os.replace(tmp, lib)  # never leave a half-written library under the real name
    version = subprocess.run([*cc, "--version"], capture_output=True, text=True).stdout
    manifest = {
        "traction_version": __version__,
        "fingerprint": fp,
        "settings": _compile_time_settings(settings),
        "sizes": config,
        "compiler": " ".join(cc),
        "compiler_version": version.splitlines()[0] if version else "",
        "cflags": cflags,
        "command": " ".join(cmd),
        "library": LIBRARY,
        "library_sha256": hashlib.sha256(lib.read_bytes()).hexdigest(),
        "casadi_version": ca.__version__,
    }
    (out / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


@dataclasses.dataclass
class StepResult:
    u: np.ndarray
    status: int
    iterations: int
    d: np.ndarray
    y_hat: np.ndarray
    Y_pred: np.ndarray
    z: np.ndarray


class GeneratedStep:
    """The compiled step, checked against the settings it is asked to serve."""

    def __init__(self, lib: ctypes.CDLL, manifest: dict, path: Path) -> None:
        self.manifest, self.path = manifest, path
        missing = [name for name in SYMBOLS if not hasattr(lib, name)]
        if missing:
            raise CodegenError(f"{path}: the library does not export {missing}")
        sizes = (ctypes.c_int * 7)()
        lib.traction_mpc_sizes(sizes)
        self.n_in, self.n_out, self.N, self.nx, self.np, self.nz, self.nrows = list(sizes)
        if not all(0 < n < 10**7 for n in sizes):
            raise CodegenError(f"{path}: the library reports implausible sizes {list(sizes)}")
        self._lib = lib
        fn = lib.traction_mpc_step
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        fn.restype = ctypes.c_int
        self._fn = fn
        cyc = lib.traction_mpc_cycle
        cyc.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        cyc.restype = ctypes.c_int
        self._cycle = cyc
        self.inp = np.zeros(self.n_in)
        self.out = np.zeros(self.n_out)
        self._pin = self.inp.ctypes.data
        self._pout = self.out.ctypes.data
        N2 = 2 * self.N
        o = 0
        self.slices = {}
        for name, n in (
            ("p", self.np),
            ("x0", self.nx),
            ("u_prev", 2),
            ("y_meas", 2),
            ("d_prev", 2),
            ("first", 1),
            ("L", 1),
            ("refs", N2),
            ("u_bounds", N2),
            ("du_bounds", N2),
            ("dp_origins", 2),
            ("Qw", 2),
        ):
            self.slices[name] = slice(o, o + n)
            o += n
        if o != self.n_in:
            raise CodegenError(f"{path}: library takes {self.n_in} inputs, loader expects {o}")

    @classmethod
    def load(cls, out_dir: str | Path, settings) -> GeneratedStep:
        d = Path(out_dir)
        mpath, lpath = d / MANIFEST, d / LIBRARY
        pred = f" --prediction-dt {settings.dt_pred_s:g}" if settings.prediction_dt_s else ""
        hint = (
            f"rebuild it for this run: traction codegen --out {d} --config LAB.toml (the run's "
            "lab file: its [mpc], [plant] and [supervisor] set the library's compile-time "
            f"settings), or --horizon {settings.horizon} --period-s {settings.period_s:g}{pred}"
        )
        if not mpath.is_file() or not lpath.is_file():
            raise CodegenError(f"no generated MPC in {d} (missing {MANIFEST} or {LIBRARY}); {hint}")
        try:
            manifest = json.loads(mpath.read_text())
        except json.JSONDecodeError as exc:
            raise CodegenError(f"{mpath} is not valid JSON ({exc}); {hint}") from exc
        built = manifest.get("settings", {})
        want = _compile_time_settings(settings)
        diff = {k: (built.get(k), v) for k, v in want.items() if built.get(k) != v}
        if diff:
            txt = ", ".join(f"{k}: built {a!r}, asked {b!r}" for k, (a, b) in diff.items())
            raise CodegenError(
                f"generated MPC in {d} was built for other settings ({txt}); ask for the "
                f"settings it was built for, or {hint}"
            )
        expected = fingerprint(settings, manifest.get("cflags", DEFAULT_CFLAGS))
        if manifest.get("fingerprint") != expected:
            raise CodegenError(
                f"generated MPC in {d} is stale: its model, QP or C sources differ from this "
                f"traction ({__version__}); {hint}"
            )
        sha = hashlib.sha256(lpath.read_bytes()).hexdigest()
        if sha != manifest.get("library_sha256"):
            raise CodegenError(f"{lpath} was changed after it was built (SHA-256 differs); {hint}")
        try:
            # PyDLL: the step keeps the GIL (see traction.plant.sim.compiled: releasing it for
            # 10 us lets the log's writer or a serial reader hold the loop up)
            lib = ctypes.PyDLL(str(lpath.resolve()))
        except OSError as exc:
            raise CodegenError(f"cannot load {lpath}: {exc}; {hint}") from exc
        missing = [name for name in SYMBOLS if not hasattr(lib, name)]
        if missing:
            raise CodegenError(
                f"{lpath} is not a traction MPC: it does not export {missing}; {hint}"
            )
        lib.traction_mpc_hash.restype = ctypes.c_char_p
        reported = lib.traction_mpc_hash()
        if not isinstance(reported, bytes) or reported.decode(errors="replace") != expected:
            raise CodegenError(f"{lpath} reports another fingerprint than its manifest; {hint}")
        try:
            return cls(lib, manifest, d)
        except CodegenError as exc:
            raise CodegenError(f"{exc}; {hint}") from None

    def reset(self) -> None:
        self._lib.traction_mpc_reset()

    def set(self, name: str, value) -> None:
        if type(value) is np.ndarray and value.ndim == 1:  # (no ravel: the loop's common case)
            self.inp[self.slices[name]] = value
        else:
            self.inp[self.slices[name]] = np.ravel(value)

    def set_recorded(self, qp: dict) -> None:
        """All inputs from one of the Python MPC's recorded steps (``MPC.last_qp``)."""
        first = qp["d_prev"] is None
        for name in ("p", "L", "x0", "u_prev", "y_meas", "refs", "u_bounds", "du_bounds"):
            self.set(name, qp[name])
        self.set("dp_origins", qp["dp_origins"])
        self.set("d_prev", (0.0, 0.0) if first else qp["d_prev"])
        self.set("first", float(first))
        self.set("Qw", qp["weights"].Q)

    def call(self) -> int:
        """Run the step on the inputs already in ``inp``; outputs in ``out``."""
        return self._fn(self._pin, self._pout)

    def cycle(self, cyc_address: int) -> int:
        """The step with the preview, the governor and the first move's check around it
        (``step.c``'s ``traction_mpc_cycle``), on the buffer at ``cyc_address``."""
        return self._cycle(self._pin, self._pout, cyc_address)

    def result(self) -> StepResult:
        o, N2 = self.out, 2 * self.N
        return StepResult(
            u=o[0:2].copy(),
            status=int(o[2]),
            iterations=int(o[3]),
            d=o[4:6].copy(),
            y_hat=o[6:8].copy(),
            Y_pred=o[8 : 8 + N2].reshape(self.N, 2).copy(),
            z=o[8 + N2 :].copy(),
        )
