"""The cable-driven instrument's departures (issue 13), each against a closed form or a
property that must hold: capstan friction of the tendon-sheath model, the play of a backlash,
the spring's stop element, the calibration draws and the forceps mismatch."""

import dataclasses
import math

import numpy as np
import pytest

from traction.model import grasp_ratio
from traction.plant import Command, SimulatedPlant, preset
from traction.plant.sim.settings import Departures, hardware_departures
from traction.settings import override

QUIET = {"sensor_imperfections": False}  # no noise, no gauge filter: the physics alone


def hard(**dep):
    """The ideal bench with chosen departures on (everything else off)."""
    s = preset("bench_ideal")
    return dataclasses.replace(s, departures=dataclasses.replace(s.departures, **QUIET, **dep))


def drive(plant, u2_profile, u1=0.0):
    out = []
    for u2 in u2_profile:
        plant.write(Command(u1, u2))
        m, tr = plant.read(), plant.truth()
        out.append((m.Fd_N, tr.Fd_N, m.du_mm, tr.du_mm, tr.ts_mm, tr.Fs_N))
    return np.array(out)


def test_sheath_friction_follows_the_capstan_law_and_sticks_at_a_reversal():
    """Kaneko et al. (1991): sliding proximally F_d = F_j e^{mu Theta} + F_c, distally
    F_d = F_j e^{-mu Theta} - F_c; at a reversal the jaw-side force F_j stays put while the
    gauge's F_d crosses the band."""
    mu_theta, Fc = 0.2, 0.05
    s = hard(sheath_friction=True, sheath_mu_theta=mu_theta, sheath_coulomb_N=Fc)
    plant = SimulatedPlant(s, seed=0)
    up = drive(plant, [0.5] * 300)  # pull the cable for 3 s
    down = drive(plant, [-0.5] * 300)
    e = math.exp(mu_theta)
    Fd, Fj = up[-100:, 0], up[-100:, 1]
    np.testing.assert_allclose(Fd, Fj * e + Fc, rtol=1e-6)
    # and the sheath's segment carries what the gauge reads: k1 (d_u - x) = F_d (a solve that
    # stopped short would leave the two apart)
    k1 = s.departures.sheath_k_N_per_mm
    assert k1 * (plant.truth().du_mm - plant._x) == pytest.approx(plant.read().Fd_N, abs=1e-8)
    loaded = down[50:][down[50:, 1] > 0.3]  # past the stick, before the cable goes slack
    assert len(loaded) > 20
    np.testing.assert_allclose(loaded[:, 0], loaded[:, 1] / e - Fc, rtol=1e-6)
    # just after the reversal: F_d has dropped, F_j has hardly moved (the cable sticks)
    Fj_turn, Fd_turn = up[-1, 1], up[-1, 0]
    k = 3
    assert Fd_turn - down[k, 0] > 0.02
    assert abs(Fj_turn - down[k, 1]) < 0.05 * (Fd_turn - down[k, 0])


def test_frictionless_sheath_is_a_series_spring():
    """mu Theta = F_c = 0: the sheath's segment is a spring in series with the distal cable,
    so the plant equals the first round's with cable_k = 1 / (1/k1 + 1/kc)."""
    k1, kc = 50.0, 200.0
    a = SimulatedPlant(
        hard(
            sheath_friction=True,
            sheath_mu_theta=0.0,
            sheath_coulomb_N=0.0,
            sheath_k_N_per_mm=k1,
            cable_k_N_per_mm=kc,
            jaw_travel=False,  # (its return spring would sit in series too)
        ),
        seed=0,
    )
    b = SimulatedPlant(hard(cable_k_N_per_mm=1.0 / (1.0 / k1 + 1.0 / kc), jaw_travel=False), seed=0)
    prof = np.concatenate([np.full(150, 0.8), np.full(100, -0.3)])
    ra, rb = drive(a, prof, u1=-0.5), drive(b, prof, u1=-0.5)
    np.testing.assert_allclose(ra, rb, atol=1e-9)


@pytest.mark.parametrize("b", [0.02, 0.1])
def test_backlash_is_a_play_between_the_motor_and_the_output(b):
    """|motor - output| <= b/2 always; after a reversal the output does not move until the
    motor has crossed the dead band b."""
    s = hard(backlash=True, backlash_upper_mm=b, backlash_lower_mm=b, driver_lag=False)
    plant = SimulatedPlant(s, seed=0)
    assert abs(plant._backlash[1] / b - 1) <= s.departures.backlash_spread  # drawn per run
    b = plant._backlash[1]
    up = drive(plant, [0.5] * 100)
    down = drive(plant, [-0.5] * 100)
    allr = np.vstack([up, down])
    motor, out = allr[:, 2], allr[:, 3]
    assert np.all(np.abs(motor - out) <= b / 2 + 1e-12)
    assert out[99] == pytest.approx(motor[99] - b / 2, abs=1e-12)  # dragged behind
    turn = motor.max()
    after = down
    stuck = (turn - after[:, 2]) < b - 1e-9
    assert np.sum(stuck) > 1
    np.testing.assert_allclose(after[stuck, 3], turn - b / 2, atol=1e-12)  # output held
    moving = (turn - after[:, 2]) > b + 1e-9
    np.testing.assert_allclose(after[moving, 3], after[moving, 2] + b / 2, atol=1e-12)


def test_spring_stop_element_gives_a_hysteresis_band_of_two_H():
    """F_s - k_s (t + n (t|t| - 3/4 T t)) is the stop element's force: +H on a long loading
    branch, -H on a long unloading one, and it changes at the pre-sliding stiffness."""
    H, kh = 0.05, 20.0
    s = hard(spring_hysteresis=True, spring_hyst_N=H, spring_hyst_k_N_per_mm=kh)
    plant = SimulatedPlant(s, seed=4)
    n = plant._spring_n
    assert abs(n) <= s.departures.spring_nonlinearity
    ks, c = plant.truth_params.ks_N_per_mm, 0.75 * s.departures.spring_fit_range_mm
    up = drive(plant, [0.6] * 250)
    down = drive(plant, [-0.6] * 150)

    def elastic(t):
        return ks * (t + n * (t * np.abs(t) - c * t))

    h_up = up[:, 5] - elastic(up[:, 4])
    h_down = down[:, 5] - elastic(down[:, 4])
    np.testing.assert_allclose(h_up[-50:], H, atol=1e-9)
    np.testing.assert_allclose(h_down[-50:], -H, atol=1e-9)
    assert np.all(np.abs(np.concatenate([h_up, h_down])) <= H + 1e-9)
    # pre-sliding: after the turn of t_s, h falls at kh per mm until it reaches -H
    ts = np.concatenate([up[:, 4], down[:, 4]])
    h = np.concatenate([h_up, h_down])
    i = int(np.argmax(ts))  # (the turn itself falls between two samples)
    inside = np.flatnonzero(np.abs(h[i + 1 :]) < H - 1e-9) + i + 1
    pairs = [k for k in inside if k + 1 in inside]
    assert pairs  # the test saw the transition
    for k in pairs:
        assert h[k + 1] - h[k] == pytest.approx(kh * (ts[k + 1] - ts[k]), rel=1e-9)


def test_calibration_and_mismatch_draws_are_seeded_bounded_and_apart_from_the_noise():
    dep = hardware_departures()
    s = dataclasses.replace(preset("bench"), departures=dep)
    a, b, c = (SimulatedPlant(s, seed=k) for k in (5, 5, 6))
    assert a.draws == b.draws and a.draws != c.draws
    quiet = dataclasses.replace(s, departures=dataclasses.replace(dep, sensor_imperfections=False))
    assert SimulatedPlant(quiet, seed=5).draws == a.draws  # the noise does not shift them
    nom = s.forceps
    for seed in range(40):
        d = SimulatedPlant(s, seed=seed).draws
        assert abs(d["truth_l2_mm"] / nom.l2_mm - 1) <= dep.mismatch_rel
        assert abs(d["truth_l3_mm"] / nom.l3_mm - 1) <= dep.mismatch_l3_rel
        assert abs(d["truth_ks_N_per_mm"] / nom.ks_N_per_mm - 1) <= dep.mismatch_ks_rel
        assert abs(d["truth_alpha0_deg"] - nom.alpha0_deg) <= dep.mismatch_alpha0_deg
        assert abs(d["truth_theta_deg"] - nom.theta_deg) <= dep.mismatch_theta_deg
        assert abs(d["camera_scale"] - 1) <= dep.camera_scale_err
        assert abs(d["gauge_bias_N"]) <= dep.gauge_bias_N


def test_camera_calibration_error_scales_and_offsets_t_s():
    """Noise off: every frame reads (1 + s) t_s + o of the t_s at its capture time."""
    s = hard(calibration_error=True)
    s = override(s, {"camera": {"latency_s": 0.0, "drop_prob": 0.0}})
    plant = SimulatedPlant(s, seed=2, record_internal=True)
    scale, off = plant._cam_scale, plant._cam_offset
    assert scale != 1.0 and off != 0.0
    seen = {}
    for _ in range(200):
        plant.write(Command(-0.5, 0.4))
        m = plant.read()
        seen[m.cam_frame_id] = (m.cam_time_s, m.ts_mm)
    t_int = np.array([r[0] for r in plant.internal])
    ts_int = np.array([r[5] for r in plant.internal])
    for ct, ts in seen.values():
        if ct > 0.01:
            assert ts == pytest.approx(scale * np.interp(ct, t_int, ts_int) + off, abs=1e-9)


def test_forceps_mismatch_changes_the_truths_grasp_ratio_not_the_nominal():
    """F_g true = G(truth) (F_j - return force); the controllers' G(nominal) differs."""
    s = hard(forceps_mismatch=True, jaw_travel=False)
    plant = SimulatedPlant(s, seed=9)
    drive(plant, [0.5] * 100, u1=-0.2)
    tr = plant.truth()
    G_true, G_nom = grasp_ratio(plant.truth_params), grasp_ratio(s.forceps)
    assert tr.Fg_N == pytest.approx(G_true * tr.Fd_N, rel=1e-12)
    assert abs(G_true / G_nom - 1) > 1e-3


def test_a_cut_s_bite_lowers_the_grasp_only_while_the_upper_driver_is_locked():
    """The scissors take squeeze off the jaws: with the drivers still F_g falls, by about
    G k_eff bite (k_eff: the cable, the spring and the tissue in series); without the switch,
    nothing changes."""
    for on in (True, False):
        s = hard(scissors_grasp=on, scissors_bite_mm=0.05)
        plant = SimulatedPlant(s, seed=0)
        drive(plant, [0.5] * 200, u1=-0.3)
        drive(plant, [0.0] * 30)  # the drivers come to rest
        before = plant.truth().Fg_N
        plant.scissors_push()
        drive(plant, [0.0] * 20)
        after = plant.truth().Fg_N
        if on:
            assert 0.003 < before - after < grasp_ratio(s.forceps) * 40.0 * 0.05
        else:
            assert after == pytest.approx(before, abs=1e-6)


def test_gauge_low_pass_bias_and_drift_have_their_closed_forms():
    """Noise off: the gauge reads F_lp + b + r t, F_lp the first-order low-pass of the cable
    force: after a step it closes on it as 1 - exp(-t / tau)."""
    tau = 0.05
    s = hard(calibration_error=True, gauge_tau_s=tau, driver_lag=False)
    s = override(
        s,
        {
            "departures": {"sensor_imperfections": True},
            "gauge": {"noise_N": 0.0, "resolution_N": 0.0},
            "camera": {"noise_mm": 0.0},
        },
    )
    plant = SimulatedPlant(s, seed=3)
    b, r = plant._gauge_bias, plant._gauge_drift
    assert b != 0 and r != 0
    drive(plant, [0.5] * 100, u1=-0.3)  # a pull into contact
    drive(plant, [2.0] * 5)  # a quick step of the cable force
    drive(plant, [0.0] * 12)  # the drivers stop (their lag): the force is constant from here
    F = plant._Fprox
    n = 40
    times, reads = [], []
    for _ in range(n):
        plant.write(Command(0.0, 0.0))
        times.append(plant.read().time_s)
        reads.append(plant.read().Fd_N)
        assert plant._Fprox == pytest.approx(F, abs=1e-12)
    t = np.array(times)
    lp = np.array(reads) - b - r * t  # what the low-pass holds
    expect = F + (lp[0] - F) * np.exp(-(t - t[0]) / tau)
    assert abs(lp[0] - F) > 0.01  # the filter was still closing on the step
    np.testing.assert_allclose(lp, expect, atol=1e-9)


def test_reference_pressure_sensor_reads_gain_times_a_play_of_the_grasp():
    s = hard(calibration_error=True)
    s = override(s, {"reference": {"Fg_hyst_N": 0.02}})
    plant = SimulatedPlant(s, seed=8)
    g, bnd = plant._ref_gain, 0.02
    assert g != 1.0
    play = 0.0
    for u2 in [0.4] * 150 + [-0.4] * 80:
        plant.write(Command(-0.2, u2))
        Fg = plant.truth().Fg_N
        play = min(max(play, Fg - bnd), Fg + bnd)
        assert plant.read().Fg_ref_N == pytest.approx(min(max(g * play, 0.0), 0.6), abs=1e-12)


def test_spring_mismatch_the_truth_s_k_s_is_not_the_nominal():
    s = hard(forceps_mismatch=True)
    plant = SimulatedPlant(s, seed=11)
    drive(plant, [0.5] * 100, u1=-0.2)
    tr = plant.truth()
    ks = plant.truth_params.ks_N_per_mm
    assert tr.Fs_N == pytest.approx(ks * tr.ts_mm, rel=1e-12)
    assert ks != s.forceps.ks_N_per_mm
    assert abs(ks / s.forceps.ks_N_per_mm - 1) <= s.departures.mismatch_ks_rel


def test_switches_must_be_booleans():
    from traction.settings import SettingsError

    with pytest.raises(SettingsError, match="backlash = 'no' must be true or false"):
        Departures(backlash="no")
    with pytest.raises(SettingsError, match="must be true or false"):
        Departures(sheath_friction=2)


def test_paper_model_turns_every_departure_off():
    s = preset("bench").paper_model()
    assert s.departures == Departures.none()
    assert not s.departures.hardware
    assert preset("bench").departures.hardware and not preset("bench_ideal").departures.hardware
