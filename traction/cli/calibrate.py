"""``traction calibrate``: the instrument's calibration on the rig, written as
``calibration.toml`` (with its data and a figure of the fit); ``--check FILE`` tells whether a
file still describes the instrument."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from traction.settings import SettingsError


def _plant(args: argparse.Namespace, settings):
    if args.plant == "sim":
        from traction.calibration import rig_settings
        from traction.plant.sim.simulated import SimulatedPlant

        return SimulatedPlant(rig_settings(settings), seed=args.seed or 0)
    from traction.cli.runs import open_serial
    from traction.plant.serial.plant import SerialLinkError

    try:
        return open_serial(args, settings.period_s)
    except SerialLinkError as exc:
        raise SettingsError(str(exc)) from None


def truth_table(cal, plant) -> list[str]:
    """The identified values against a simulated instrument's truth (``plant.draws``)."""
    from traction.calibration.truth import truth_of

    truth = truth_of(plant)
    p = cal.params
    rows = [
        "| parameter | calibrated | +- (95 %) | truth | error / uncertainty |",
        "|---|---|---|---|---|",
    ]
    for n in p.identified:
        v, u, t = p.values[n], p.uncertainty[n], truth.get(n, math.nan)
        z = (v - t) / u if u > 0 else math.inf
        flag = "" if abs(z) <= 1.0 else " (outside)"
        rows.append(f"| {n} | {v:.5g} | {u:.2g} | {t:.5g} | {z:+.2f}{flag} |")
    return rows


def plot_fit(result, path: Path) -> Path:
    """The fit against the recording: the gauge (measured, fitted), the pressure sensor
    (measured, G F_j), the gauge's residual."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    s = result.series
    t = s["time_s"]
    fig, ax = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
    seg = np.asarray(s["segment"])
    names = result.segment_names
    for k in range(len(names)):
        w = np.where(seg == k)[0]
        if len(w) == 0:
            continue
        for a in ax:
            a.axvspan(t[w[0]], t[w[-1]], color=f"C{k % 10}", alpha=0.06, lw=0)
        ax[0].text(
            0.5 * (t[w[0]] + t[w[-1]]),
            1.0,
            names[k].replace("_", " "),
            transform=ax[0].get_xaxis_transform(),
            ha="center",
            va="bottom",
            fontsize=6,
        )
    ax[0].plot(t, s["Fd_N"], lw=0.8, label="gauge F_d (measured)")
    ax[0].plot(t, s["Fd_fit_N"], lw=0.8, ls="--", label="model")
    ax[0].plot(t, s["Fp_ref_N"], lw=0.6, alpha=0.6, label="reference F_p (pull gauge)")
    ax[0].set_ylabel("N")
    ax[0].legend(fontsize=8, loc="upper left")
    ax[1].plot(t, s["Fg_ref_N"], lw=0.8, label="pressure sensor (reference F_g)")
    ax[1].plot(t, s["Fg_fit_N"], lw=0.8, ls="--", label="G F_j (the model, as estimated)")
    ax[1].set_ylabel("N")
    ax[1].legend(fontsize=8, loc="upper left")
    r = np.asarray(s["Fd_N"]) - np.asarray(s["Fd_fit_N"])
    ax[2].plot(t, 1e3 * r, lw=0.6)
    ax[2].set_ylabel("gauge residual, mN")
    ax[2].text(
        0.01,
        0.95,
        "the jaws' travel before contact (close) and the release are outside the "
        "fit's model: their residual shows it",
        transform=ax[2].transAxes,
        fontsize=7,
        va="top",
    )
    ax[2].set_xlabel("plant time, s")
    rms = result.residual_rms
    fig.suptitle(
        f"calibration fit: gauge residual {1e3 * rms['gauge_N']:.1f} mN RMS, "
        f"reference F_g {1e3 * rms['Fg_ref_N']:.1f} mN, reference F_p "
        f"{1e3 * rms['Fp_ref_N']:.1f} mN (the values: calibration.toml)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _check(args, plant, forceps, theta) -> int:
    """Run the excitation again and compare a fresh fit with the file's values: each within
    the two uncertainties combined."""
    from traction.calibration import calibrate, check_instrument, instrument_id, read

    old = read(args.check)
    if args.plant == "sim":
        from traction.calibration.store import simulated_id

        plant_id = simulated_id(plant.settings, plant.seed)
    else:
        plant_id = instrument_id(plant)
    check_instrument(old, plant_id)
    if args.plant == "sim":
        print(
            "note: a simulated instrument repeats its seed's noise too, so the check compares "
            "the file with this instrument's settings; on a device it is a new recording",
            file=sys.stderr,
        )
    new, _, _ = calibrate(plant, forceps, theta, seed=args.seed)
    rows = [
        "| value | file | now | difference / combined uncertainty | ok |",
        "|---|---|---|---|---|",
    ]
    bad = []
    for n in old.params.identified:
        a, b = old.params.values[n], new.params.values[n]
        u = math.hypot(old.params.uncertainty[n], new.params.uncertainty[n])
        z = abs(a - b) / u if u > 0 else math.inf
        ok = z <= 1.0
        if not ok:
            bad.append(n)
        rows.append(f"| {n} | {a:.5g} | {b:.5g} | {z:.2f} | {'yes' if ok else 'NO'} |")
    print("\n".join(rows))
    if bad:
        print(
            f"calibration {args.check}: {len(bad)} value(s) moved beyond their uncertainty "
            f"({', '.join(bad)}): calibrate again",
            file=sys.stderr,
        )
        return 1
    print(f"calibration {args.check}: holds (every identified value within its uncertainty)")
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    from traction.calibration import calibrate, write
    from traction.cli.config import _plant_settings

    settings = _plant_settings(args)
    theta = settings.forceps.theta_deg
    plant = _plant(args, settings)
    try:
        if args.check:
            return _check(args, plant, settings.forceps, theta)
        print(
            f"calibrating at theta {theta:g} deg on the {args.plant} plant "
            "(the rig's script: tare, grasp up/down, pull up/down, release)",
            file=sys.stderr,
        )
        cal, result, rec = calibrate(plant, settings.forceps, theta, seed=args.seed)
    finally:
        close = getattr(plant, "close", None)
        if callable(close):
            close()
    if args.plant == "sim":  # the experiment's instrument (the rig's tissue is not part of it)
        import dataclasses

        from traction.calibration.store import simulated_id

        cal = dataclasses.replace(cal, instrument=simulated_id(settings, args.seed or 0))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = write(out / "calibration.toml", cal, rec.data, {"fit_evaluations": result.nfev})
    if not args.no_figure:
        plot_fit(result, out / "calibration.png")
    print(
        f"calibration: {rec.duration_s:.1f} s of plant time, gauge residual "
        f"{1e3 * result.residual_rms['gauge_N']:.2f} mN RMS -> {path}"
    )
    if args.plant == "sim":
        print("\n".join(truth_table(cal, plant)))
    return 0


def add_parser(sub, plant_args) -> None:
    k = sub.add_parser(
        "calibrate",
        help="calibrate the instrument on the rig (its reference sensors): calibration.toml",
    )
    plant_args(k)
    k.add_argument("--plant", choices=["sim", "serial"], default="sim")
    k.add_argument("--port", help="the device (or emulator) path for --plant serial")
    k.add_argument("--baud", type=int, default=None)
    k.add_argument("--watchdog-ms", type=int, default=None)
    k.add_argument("--lockstep", action="store_true", default=None)
    k.add_argument("--reconnect", type=float, default=None)
    k.add_argument("--seed", type=int, default=None, help="the simulated instrument's seed (0)")
    k.add_argument("--out", default="calibration", help="output folder (default: calibration)")
    k.add_argument("--no-figure", action="store_true", help="skip calibration.png")
    k.add_argument(
        "--check",
        default=None,
        metavar="FILE",
        help="run the script again and tell whether FILE still describes this instrument",
    )
    k.set_defaults(func=cmd_calibrate)
