"""The supervisor's watch on its inputs: each control period the measurement and the estimate
are checked (sensor values, camera, gauge, the commands the drivers execute, travel ends, the
cable relation between the sensors, the forces and the pull) and each condition set on or off.
"""

from __future__ import annotations

import bisect
import math

from traction.contracts import Estimate, Flags, Measurement
from traction.supervisor.causes import text, why
from traction.supervisor.settings import INF, SupervisorSettings

# the flags as plain ints: IntFlag's own & is Python code, 1 us a test at 1 kHz
_GAUGE_SATURATED = int(Flags.GAUGE_SATURATED)
_SEQ_GAP = int(Flags.SEQ_GAP)
_STALE = int(Flags.STALE)


class ConditionChecks:
    """The condition checks of :class:`~traction.supervisor.core.Supervisor`, which this is
    mixed into: the state they read and keep is made in ``Supervisor.reset``, and each
    condition is set with ``Supervisor._set``."""

    settings: SupervisorSettings
    T: float
    kt: float

    def _check_inputs(self, t: float, m: Measurement, est: Estimate) -> None:
        s = self.settings
        vals = {"F_d": m.Fd_N, "d_l": m.dl_mm, "d_u": m.du_mm}
        if m.cam_frame_id >= 0:
            vals["t_s"] = m.ts_mm
        bad = [k for k, v in vals.items() if not math.isfinite(v)]
        rng = [
            k
            for k, v, lo, hi in (
                ("d_l", m.dl_mm, s.dl_min_mm - 1, s.dl_max_mm + 1),
                ("d_u", m.du_mm, s.du_min_mm - 1, s.du_max_mm + 1),
            )
            if math.isfinite(v) and not lo <= v <= hi
        ]
        self._set(
            t,
            "sensor_invalid",
            bool(bad or rng or self._garbage or not est.healthy),
            why("sensor_invalid", self, bad, rng),
        )
        sat = bool(m.flags & _GAUGE_SATURATED) or (
            math.isfinite(m.Fd_N) and abs(m.Fd_N) >= s.gauge_range_N
        )
        self._set(t, "gauge_saturated", sat, why("gauge_saturated", self, m.Fd_N))
        age = m.camera_age_s
        self._set(
            t,
            "camera_stale",
            math.isfinite(age) and age > s.camera_stale_s,
            why("camera_stale", self, age),
        )
        prev = self._last_meas
        backwards = False
        if prev is not None and m.cam_frame_id != prev.cam_frame_id:
            self._same_ts = self._same_ts + 1 if m.ts_mm == prev.ts_mm else 0
            backwards = bool(self._frames) and m.cam_frame_id < self._frames[-1][0]
            self._frames.append((m.cam_frame_id, t))
            self._frames_frac = None
        self._set(
            t,
            "camera_out_of_order",
            backwards,
            lambda: text("camera_out_of_order", self, m.cam_frame_id, self._frames[-2][0]),
        )
        while self._frames and self._frames[0][1] < t - 2.0:
            self._frames.popleft()
            self._frames_frac = None
        if len(self._frames) >= 2:
            if self._frames_frac is None:  # (the window changes with a frame, not a period)
                # missing ids over the window's id range (ids out of order count once each)
                ids = {f for f, _ in self._frames}
                span = max(ids) - min(ids) + 1
                self._frames_frac = min(max(1.0 - len(ids) / span, 0.0), 1.0)
            frac = self._frames_frac
        else:
            frac = 0.0 if age <= s.camera_stale_s else 1.0
        self._set(
            t,
            "camera_degraded",
            frac > s.camera_drop_frac,
            why("camera_degraded", self, frac),
        )
        moving = max(abs(m.u1_applied_mm_s), abs(m.u2_applied_mm_s)) > 0.05
        if prev is not None:
            # identical readings count whatever the drivers do; the run of them is evidence of
            # a stuck gauge only if the drivers moved meanwhile. It clears only when the gauge
            # reads something new (holding still must not make a stuck gauge look fine)
            if m.Fd_N == prev.Fd_N:
                self._same_fd += 1
                self._moved_same = self._moved_same or moving
            else:
                self._same_fd, self._moved_same = 0, moving
        self._set(
            t,
            "gauge_stuck",
            self._same_fd >= s.gauge_stuck_periods and self._moved_same,
            why("gauge_stuck", self, m.Fd_N, self._same_fd),
        )
        f = self._fd
        if math.isfinite(m.Fd_N):
            f.append(m.Fd_N)
            if len(f) >= 3:  # the window's second differences, kept beside it (same order)
                self._d2.append(f[-1] - 2 * f[-2] + f[-3])
        # at least 30 readings: over 10 (8 second differences) a white gauge at half the limit
        # read above it once in a few thousand windows (a hypothesis test found one)
        if len(f) >= 30:
            d2 = self._d2
            rms = math.sqrt(_plain_sum(x * x for x in d2) / len(d2) / 6.0)  # white noise std
            self._set(
                t,
                "gauge_noisy",
                rms > s.gauge_noise_N,
                why("gauge_noisy", self, rms),
            )
        # a frame's id and capture time advance together: a capture time that moves with
        # the id kept (a camera repeating one frame's content with fresh stamps) or an id
        # that moves with the time kept is not a camera working
        # (a capture time that is not a number is the same as the last one that was not)
        key = (m.cam_frame_id, m.cam_time_s)
        if self._cam_key is not None and m.cam_frame_id >= 0:
            same_id = key[0] == self._cam_key[0]
            same_t = _same_time(key[1], self._cam_key[1])
            if not (same_id and same_t):
                self._cam_odd = self._cam_odd + 1 if same_id != same_t else 0
        self._cam_key = key
        self._set(
            t,
            "camera_frozen",
            self._same_ts >= s.camera_frozen_frames or self._cam_odd >= 3,
            why(
                "camera_frozen",
                self,
                self._same_ts >= s.camera_frozen_frames,
                self._same_ts,
                m.ts_mm,
                m.cam_frame_id,
            ),
        )
        self._check_applied(t, m)
        self._check_travel(t, m)
        self._check_cable(t, m)
        gap = bool(m.flags & _SEQ_GAP)
        stale = bool(m.flags & _STALE)
        if gap:
            self._gaps.append(t)
        while self._gaps and self._gaps[0] < t - 1.0:
            self._gaps.popleft()
        self._set(t, "frame_gap", gap, why("frame_gap", self, len(self._gaps)))
        self._set(t, "frames_lost", stale, why("frames_lost", self))
        self._last_meas = m

    _NOT_OWN = int(
        Flags.COMMAND_CLIPPED
        | Flags.LOWER_AT_TRAVEL_LIMIT
        | Flags.UPPER_AT_TRAVEL_LIMIT
        | Flags.BAD_COMMAND
        | Flags.WATCHDOG_TRIPPED
        | Flags.STALE
    )

    def _check_applied(self, t: float, m: Measurement) -> None:
        """The drivers execute what this host sent: the applied velocity the device reports
        lies within ``command_tol_mm_s`` of the range of the last few commands (the device
        may not have the newest yet). Not while the device says it changed the command
        itself (clipped, at a travel end, a bad command, its watchdog)."""
        s = self.settings
        bad = False
        while len(self._sent) > 1 and self._sent[1][0] < t - s.command_window_s:
            self._sent.popleft()  # keep the newest command older than the window, too
        if not (m.flags & self._NOT_OWN):
            for i, a in enumerate((m.u1_applied_mm_s, m.u2_applied_mm_s)):
                sent = [u[i + 1] for u in self._sent]
                if not (
                    math.isfinite(a)
                    and min(sent) - s.command_tol_mm_s <= a <= max(sent) + s.command_tol_mm_s
                ):
                    bad = True
        self._set(
            t,
            "command_mismatch",
            bad,
            why(
                "command_mismatch", self, m.u1_applied_mm_s, m.u2_applied_mm_s, *self._sent[-1][1:]
            ),
        )

    def _check_travel(self, t: float, m: Measurement) -> None:
        s, e = self.settings, self.settings.travel_margin_mm
        at = [
            name
            for name, x, lo, hi in (
                ("lower", m.dl_mm, s.dl_min_mm, s.dl_max_mm),
                ("upper", m.du_mm, s.du_min_mm, s.du_max_mm),
            )
            # beyond the range by more than 1 mm the encoder is wrong (sensor_invalid)
            if math.isfinite(x) and (lo - 1 <= x <= lo + e or hi - e <= x <= hi + 1)
        ]
        self._set(t, "travel_end", bool(at), why("travel_end", self, at))

    def _check_cable(self, t: float, m: Measurement) -> None:
        """Camera, upper encoder and gauge against each other: the cable between the upper
        driver and the spring stretches with F_d, so r = d_u - t_s - c F_d (at each frame's
        capture time) stays put while the jaws are closed. A camera or encoder drifting, or
        a gauge drifting fast, moves it; the check runs while F_d has stayed above
        ``cable_arm_N`` over the window (an opening or closing jaw moves r by its travel)."""
        s = self.settings
        if not (math.isfinite(m.du_mm) and math.isfinite(m.Fd_N)):
            return
        if self._uf and t < self._uf[-1][0]:
            self._uf_ordered = False  # (never, from an admitted clock; then the plain scan)
        self._uf.append((t, m.du_mm, m.Fd_N))
        while self._uf and self._uf[0][0] < t - 1.0:
            self._uf.popleft()
        if len(self._uf) == 1:
            self._uf_ordered = True
        armed = m.Fd_N > s.cable_arm_N
        prev = self._last_meas
        new = prev is not None and m.cam_frame_id >= 0 and m.cam_frame_id != prev.cam_frame_id
        if not armed:
            self._cable.clear()
        elif new and math.isfinite(m.ts_mm) and math.isfinite(m.cam_time_s):
            c = m.cam_time_s
            near = _nearest(self._uf, c, self._uf_ordered)  # the period the frame saw
            self._cable.append((c, near[1] - m.ts_mm - s.cable_mm_per_N * near[2], near[2]))
        while self._cable and self._cable[0][0] < t - s.cable_window_s:
            self._cable.popleft()
        moved = 0.0
        if (
            len(self._cable) >= 10
            and self._cable[-1][0] - self._cable[0][0] > 0.5 * s.cable_window_s
            and abs(self._cable[-1][2] - self._cable[0][2]) < s.cable_dF_N
        ):
            # while F_d stays put (a compliance known only roughly then cancels)
            r = [x for _, x, _ in self._cable]
            moved = _plain_sum(r[-5:]) / 5 - _plain_sum(r[:5]) / 5
        self._set(
            t,
            "sensor_inconsistent",
            abs(moved) > s.cable_residual_mm,
            why("sensor_inconsistent", self, moved),
        )

    def _check_pull(self, t: float, m: Measurement, est: Estimate, pulls: bool) -> None:
        """A tissue that is held resists a pull: the jaws (x = d_l + t_s) pulled
        ``pull_slack_mm`` further within 1 s while F_p never rose above ``pull_slack_N`` means
        the tissue is not held (it slipped before the pull built up, which ``grasp_lost``
        cannot see) or a force sensor is wrong. (Measured on the hard bench: chicken's first
        pull from a pushed-in touch moves 1.5 mm in 1 s for +0.05 N, and a cut lets the pull
        follow 2 mm in 1 s at F_p ~ 0.2 N; neither is a lost grasp.) ``pulls`` is False
        while the controller moves without a tissue load (moving a cut-off piece out)."""
        s = self.settings
        x = m.dl_mm + est.ts_mm
        if not (pulls and math.isfinite(x) and math.isfinite(est.Fp_N)):
            self._pull.clear()
            return
        self._pull.append((t, x, est.Fp_N))
        while self._pull and self._pull[0][0] < t - 1.0 - 1e-9:
            self._pull.popleft()
        t0, x0, f0 = self._pull[0]
        dx, df = x - x0, est.Fp_N - f0
        # the tangent the tissue shows, for the force filter: remembered for ~10 s (a fast
        # move makes the estimate lag, and the tangent look small, just when it matters)
        self._k_obs *= math.exp(-self.T / 10.0)
        if dx > 0.2 and df > 0:
            self._k_obs = max(self._k_obs, min(df / dx, 5.0))
        fmax = max(f for _, _, f in self._pull) if dx > s.pull_slack_mm else INF
        self._set(
            t,
            "pull_without_force",
            fmax <= s.pull_slack_N,
            why("pull_without_force", self, dx, t - t0, fmax),
        )

    def _check_forces(self, t: float, est: Estimate) -> None:
        s = self.settings
        if not (math.isfinite(est.Fg_N) and math.isfinite(est.Fp_N)):
            return
        self._set(
            t,
            "Fg_over_limit",
            est.Fg_N > s.Fg_max_N,
            why("Fg_over_limit", self, est.Fg_N),
        )
        self._set(
            t,
            "Fp_over_limit",
            est.Fp_N > s.Fp_max_N,
            why("Fp_over_limit", self, est.Fp_N),
        )
        self._set(
            t,
            "spring_over_range",
            est.Fs_N > s.Fs_max_N,
            why("spring_over_range", self, est.Fs_N),
        )
        self._set(
            t,
            "spring_under_range",
            est.Fs_N < s.Fs_min_N,
            why("spring_under_range", self, est.Fs_N),
        )
        self._hist.append((t, est.Fp_N, est.dp_mm))
        while self._hist and self._hist[0][0] < t - 0.1 - 1e-9:
            self._hist.popleft()
        t0, fp0, dp0 = self._hist[0]
        unexplained = (est.Fp_N - fp0) - self.kt * (est.dp_mm - dp0)
        self._set(
            t,
            "force_jump",
            abs(unexplained) > s.jump_N and (est.Fp_N - fp0) > 0,
            lambda: text("force_jump", self, est.Fp_N - fp0, t - t0, self.kt * (est.dp_mm - dp0)),
        )
        # only a pull can be lost, and only as much of it as there was: a pull of at least
        # grasp_lost_N that collapses (a push into the tissue, the touch, or an estimate
        # swinging negative while the jaws close is not a lost grasp), and stays collapsed for
        # grasp_lost_s (measured on the hard bench: the observer's F_p dips by 0.26 N for
        # 20-30 ms at theta 10 while the backlash inverse works; the truth does not)
        collapsed = (
            fp0 > s.grasp_lost_N
            and fp0 - est.Fp_N > s.grasp_lost_N
            and est.Fp_N < 0.5 * fp0
            and est.dp_mm >= dp0 - 0.05
        )
        collapsed = collapsed and not self.letting_go  # an abort lets the tissue go
        if not collapsed:
            self._collapse_since = None
        elif self._collapse_since is None:
            self._collapse_since = t
        self._set(
            t,
            "grasp_lost",
            collapsed and t - self._collapse_since >= s.grasp_lost_s - 1e-9,
            lambda: text("grasp_lost", self, fp0, est.Fp_N, t - t0),
        )


def _nearest(window, c: float, ordered: bool):
    """``min(window, key=lambda x: abs(x[0] - c))`` (the first of equals), by bisection
    where the window's times are in order (they are, from an admitted clock), else by the
    scan: a 1 s window at 1 kHz is a thousand entries, searched at every camera frame.

    In order, the computed distance |t - c| never rises towards c from the left (rounding
    is monotone), so the entries at the least distance left of c are the last ones before
    it: the first of them is found by a second bisection. (Different times can be at one
    distance once rounded: 0 and 2.6e-44 are both 1.0 from 1.0.)"""
    n = len(window)
    if n < 2 or not ordered or not math.isfinite(c):
        return min(window, key=lambda x: abs(x[0] - c))
    j = bisect.bisect_left(window, c, key=_time)
    if j == 0:
        return window[0]
    d_left = abs(window[j - 1][0] - c)
    if j < n and abs(window[j][0] - c) < d_left:
        return window[j]
    i = bisect.bisect_left(window, -d_left, 0, j, key=lambda x: -abs(x[0] - c))
    return window[i]


def _time(x) -> float:
    return x[0]


def _plain_sum(values) -> float:
    """Left to right in doubles, as the C twin adds (and as ``sum`` did before Python 3.12,
    whose ``sum`` of floats compensates its rounding)."""
    total = 0.0
    for v in values:
        total += v
    return total


def _same_time(a: float, b: float) -> bool:
    """Equal capture times, two that are not numbers counting as equal (a tuple's ``==``
    said so only for the same NaN object)."""
    return a == b or (a != a and b != b)
