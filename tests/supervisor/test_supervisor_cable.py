"""The cable check (``sensor_inconsistent``) at its edges, in both engines: camera, upper encoder
and gauge against each other through the cable's stretch, r = d_u - t_s - c F_d, which stays
put while the jaws are closed. The streams are built from that physics (the camera sees the
spring at its capture time, late), so a correct check is silent on them and a sensor that
departs from it by more than ``cable_residual_mm`` over the window is caught."""

import math
import os
import shutil

import pytest

from tests.supervisor.test_supervisor import HOLD, T, est, meas
from traction.supervisor import SupervisorSettings, make_supervisor

HAVE_CC = shutil.which(os.environ.get("CC", "cc").split()[0]) is not None
ENGINES = [
    "python",
    pytest.param("compiled", marks=pytest.mark.skipif(not HAVE_CC, reason="no C compiler")),
]


def grasp(
    n,
    *,
    c=0.025,
    Fd=lambda t: 1.0,
    du=lambda t: 1.0,
    offset=lambda t: 0.0,
    lag_s=0.0,
    t0=0.0,
    cam_hz=30,
    live=True,
):
    """A held grasp at 100 Hz with a 30 Hz camera whose frames arrive ``lag_s`` after their
    capture: the spring sits at t_s = d_u - 0.2 - c F_d (the cable's stretch) at the capture
    time; the camera reads it plus ``offset`` (a camera drifting or jumping)."""
    out = []
    for k in range(n):
        t = t0 + k * T
        fid = math.floor((t - lag_s) * cam_hz + 1e-9)
        cam_t = fid / cam_hz
        ts = du(cam_t) - 0.2 - c * Fd(cam_t) + offset(cam_t) + 1e-4 * ((3 * fid) % 5 - 2)
        g = Fd(t) + live * 1e-4 * ((7 * k) % 5 - 2)  # a live gauge, never stuck
        m = meas(t, Fd_N=g, du_mm=du(t), ts_mm=ts, cam_frame_id=fid, cam_time_s=cam_t)
        out.append((m, est(t, Fd_N=g, ts_mm=ts, du_mm=du(t))))
    return out


def first_alarm(engine, steps, **settings):
    """The time of the first ``sensor_inconsistent``, or None; the drivers hold still (the
    device reports the hold it was sent)."""
    sup = make_supervisor(SupervisorSettings(**settings), T, engine=engine)
    for m, e in steps:
        sup.step(m.time_s, m, e, HOLD)
        for ev in sup.pop_events():
            if ev.kind == "sensor_inconsistent":
                return ev.time_s
    return None


def step_at(t_step, size):
    return lambda t: size if t >= t_step else 0.0


@pytest.mark.parametrize("engine", ENGINES)
def test_a_camera_jump_past_the_residual_is_caught_and_one_within_it_is_not(engine):
    # residual 0.1 mm: a jump of 0.13 mm (either way) moves r past it, 0.07 mm does not
    for size in (0.13, -0.13):
        t = first_alarm(engine, grasp(500, offset=step_at(2.5, size)))
        assert t is not None and 2.5 < t < 2.8, (size, t)
    for size in (0.07, -0.07):
        assert first_alarm(engine, grasp(500, offset=step_at(2.5, size))) is None, size
    # the residual is the setting's: 0.05 mm catches what 0.1 mm let pass
    assert first_alarm(engine, grasp(500, offset=step_at(2.5, 0.07)), cable_residual_mm=0.05)


@pytest.mark.parametrize("engine", ENGINES)
def test_the_cable_stretch_is_taken_out_with_the_set_compliance(engine):
    # F_d rising 0.9 N (within cable_dF_N) on a cable of 0.2 mm/N moves t_s 0.18 mm: the
    # stretch, not a sensor, when the setting knows the cable
    Fd = lambda t: 1.0 + 0.9 * min(max(t - 1.0, 0.0), 1.0)  # noqa: E731
    assert first_alarm(engine, grasp(400, c=0.2, Fd=Fd), cable_mm_per_N=0.2) is None
    # the same cable taken as stiff (0.025 mm/N) leaves 0.16 mm of it to explain
    assert first_alarm(engine, grasp(400, c=0.2, Fd=Fd), cable_mm_per_N=0.025) is not None


@pytest.mark.parametrize("engine", ENGINES)
def test_a_large_change_of_the_gauge_waits_for_a_steady_one(engine):
    # F_d changing by more than cable_dF_N inside the window: a compliance known only roughly
    # does not cancel, so the check waits (here the setting's compliance is wrong by 0.1 mm/N)
    Fd = lambda t: 1.0 + 1.5 * min(max(t - 1.0, 0.0), 1.0)  # noqa: E731
    steps = grasp(300, c=0.125, Fd=Fd)
    assert first_alarm(engine, steps, cable_mm_per_N=0.025) is None
    # with a limit above the change it judges, and the wrong compliance shows (0.15 mm)
    assert first_alarm(engine, steps, cable_mm_per_N=0.025, cable_dF_N=2.0) is not None


@pytest.mark.parametrize("engine", ENGINES)
def test_the_camera_is_compared_with_the_encoder_at_its_capture_time(engine):
    # the upper driver swings 0.5 mm at 0.5 Hz (1.6 mm/s at most) and the frames arrive 0.1 s
    # after their capture: against the encoder's newest reading they would be 0.16 mm off
    du = lambda t: 1.0 + 0.5 * math.sin(math.pi * t)  # noqa: E731
    assert first_alarm(engine, grasp(600, du=du, lag_s=0.1)) is None
    # and a camera drifting 0.1 mm/s over the same swing is still caught
    drift = lambda t: 0.1 * max(t - 2.0, 0.0)  # noqa: E731
    assert first_alarm(engine, grasp(600, du=du, lag_s=0.1, offset=drift)) is not None


@pytest.mark.parametrize("engine", ENGINES)
def test_the_check_runs_only_while_the_jaws_stay_closed(engine):
    # F_d at the arming force exactly is not above it: a camera jump goes unjudged
    steps = grasp(500, Fd=lambda t: 0.1, offset=step_at(2.5, 0.3), live=False)
    assert first_alarm(engine, steps, cable_arm_N=0.1) is None
    assert first_alarm(engine, steps, cable_arm_N=0.09) is not None
    # the jaws opened (F_d 0.05 N) for 0.3 s, then closed again: the window starts anew, and
    # a camera that moved while they were open (the jaws' travel) is no inconsistency
    Fd = lambda t: 0.05 if 2.0 <= t < 2.3 else 1.0  # noqa: E731
    offset = step_at(2.15, 0.3)
    assert first_alarm(engine, grasp(600, Fd=Fd, offset=offset)) is None


@pytest.mark.parametrize("engine", ENGINES)
def test_the_check_waits_for_half_a_window_of_frames(engine):
    # the camera jumps 0.3 mm 0.2 s after the jaws close: the check has too few frames over
    # too short a span until half the window (1 s) has passed since the jaws closed
    Fd = lambda t: 1.0 if t >= 1.0 else 0.0  # noqa: E731
    t = first_alarm(engine, grasp(400, Fd=Fd, offset=step_at(1.2, 0.3)))
    assert t is not None and 2.0 <= t <= 2.1, t
    # a window of 4 s waits 2 s
    t = first_alarm(engine, grasp(500, Fd=Fd, offset=step_at(1.2, 0.3)), cable_window_s=4.0)
    assert t is not None and 3.0 <= t <= 3.1, t


@pytest.mark.parametrize("engine", ENGINES)
def test_the_check_judges_on_ten_frames_at_least(engine):
    # a 0.2 s window holds at most 7 frames of a 30 Hz camera: too few to judge, whatever
    # they show; a 100 Hz camera fills it, and its jump is caught
    steps = grasp(400, offset=step_at(2.0, 1.0))
    assert first_alarm(engine, steps, cable_window_s=0.2) is None
    steps = grasp(400, offset=step_at(2.0, 0.3), cam_hz=100)
    t = first_alarm(engine, steps, cable_window_s=0.2)
    assert t is not None and 2.0 < t < 2.1, t


def test_each_frame_is_matched_to_the_nearest_period_of_the_last_second_in_any_order():
    """The period a frame saw is the nearest (the first of equals) among the last second's
    periods with a gauge and an upper encoder reading, whatever order the steps' times come
    in (a caller's clock may step back or stand; a long gap empties the window), counted
    from frame 0 on. The reference keeps the window as the check does (the oldest entry
    dropped while more than a second old) and searches it by brute force: what is checked is
    the search, which bisects while the times are in order. Then frames captured exactly a
    second before they arrive: the period a second old is still in the window."""
    import numpy as np

    from traction.supervisor import Supervisor as ReferenceSupervisor

    rng = np.random.default_rng(11)
    for _ in range(25):
        # (at a period of 1/128 s: the window's bound, twice its span in periods, is not hit)
        sup = ReferenceSupervisor(SupervisorSettings(cable_window_s=10.0), 1 / 128)
        kept: list[tuple[float, float, float]] = []  # (t, d_u, F_d), as the window keeps them
        t, fid, prev_fid, checked = 0.0, -1, None, 0
        for k in range(400):
            r = rng.random()
            if r < 0.004:
                t += 154 / 128  # a gap: the window empties to the new period
            elif r < 0.85:
                t += 1 / 128
            elif r < 0.92:
                pass  # the clock stands
            else:
                t -= int(rng.integers(1, 4)) / 128  # the clock steps back
            du = 1.0 + 0.5 * math.sin(k / 7.0) if rng.random() > 0.05 else math.nan
            Fd = 1.0 + 0.3 * rng.random()
            if k >= 3 and rng.random() < 0.4:
                fid += 1  # a new frame (the first one is frame 0)
            lag = int(rng.integers(0, 8) if rng.random() < 0.8 else rng.integers(124, 132)) / 128
            cam_t = t - lag
            ts = 0.3 + 0.01 * rng.random()
            m = meas(t, Fd_N=Fd, du_mm=du, ts_mm=ts, cam_frame_id=fid, cam_time_s=cam_t)
            if math.isfinite(du):
                kept.append((t, du, Fd))
                while kept and kept[0][0] < t - 1.0:
                    kept.pop(0)
            sup.step(t, m, est(t), HOLD)
            sup.pop_events()
            new = prev_fid is not None and fid >= 0 and fid != prev_fid
            if new and math.isfinite(du):
                near = min(kept, key=lambda x: abs(x[0] - cam_t))
                want = (cam_t, near[1] - ts - sup.settings.cable_mm_per_N * near[2], near[2])
                assert sup._cable[-1] == want, (k, t, cam_t)
                checked += 1
            prev_fid = fid
        assert checked > 50
    # every frame captured exactly a second before it arrives: the period it saw is the one
    # exactly a second old, still in the window
    sup = ReferenceSupervisor(SupervisorSettings(cable_window_s=10.0), T)
    for k in range(256):
        t = k / 128
        m = meas(t, Fd_N=1.0, du_mm=k / 1024, ts_mm=0.3, cam_frame_id=k, cam_time_s=t - 1.0)
        sup.step(t, m, est(t), HOLD)
        if k >= 128:
            assert sup._cable[-1][1] == (k - 128) / 1024 - 0.3 - sup.settings.cable_mm_per_N
