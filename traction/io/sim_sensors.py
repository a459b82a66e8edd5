"""The simulated plant's sensors: the camera's frames, the gauge, encoders and references.

Mixed into :class:`~traction.io.simulated.SimulatedPlant` (its settings, state and random
generator): frames captured at the camera's rate, delivered after their latency, with noise
and drops; the gauge low-passed, biased, noisy, quantised and saturating; the encoders
quantised; the reference sensors with their gain error, hysteresis and ranges. Each period
:meth:`_SensorModel._sample` gives the :class:`~traction.io.interface.Measurement`.
"""

from __future__ import annotations

import math

from traction.io.interface import Flags, Measurement


def _quantize(x: float, step: float) -> float:
    return round(x / step) * step if step > 0 else x


class _SensorModel:
    """What the plant's sensors report, mixed into
    :class:`~traction.io.simulated.SimulatedPlant`."""

    def _capture(self, c: float, ts: float) -> None:
        cam = self.settings.camera
        n = self._cam_next_n
        self._cam_next_n += 1
        ts = self._cam_scale * ts + self._cam_offset  # calibration error (1 and 0 if off)
        if self.settings.departures.sensor_imperfections:
            ts = ts + cam.noise_mm * self.rng.standard_normal()
            if self.rng.random() < cam.drop_prob:
                return
        self._cam_pending.append((c + self._cam_latency, n - self._cam_n0, c, ts))

    def _deliver(self, now: float) -> None:
        while self._cam_pending and self._cam_pending[0][0] <= now + 1e-12:
            _, fid, c, ts = self._cam_pending.popleft()
            self._cam_latest = (fid, c, ts)

    def _sample(self) -> Measurement:
        s = self.settings
        imperf = s.departures.sensor_imperfections
        rng = self.rng
        flags = self._flags_cmd
        # the gauge reads the proximal cable force (sheath friction), low-passed, biased
        Fd = self._Fd_filt + self._gauge_bias + self._gauge_drift * self._k * self._h
        if imperf:
            Fd = _quantize(Fd + s.gauge.noise_N * rng.standard_normal(), s.gauge.resolution_N)
        if abs(Fd) >= s.gauge.range_N:
            Fd = math.copysign(s.gauge.range_N, Fd)
            flags |= Flags.GAUGE_SATURATED
        dl, du = (d.pos for d in self._drivers)
        if imperf:
            dl = _quantize(dl, s.encoder.resolution_mm)
            du = _quantize(du, s.encoder.resolution_mm)
        for drv, bit in zip(
            self._drivers, (Flags.LOWER_AT_TRAVEL_LIMIT, Flags.UPPER_AT_TRAVEL_LIMIT), strict=True
        ):
            if drv.at_limit:
                flags |= bit
        Fg_r = Fp_r = math.nan
        ref = s.reference
        if ref.enabled:
            b = self._ref_hyst
            self._ref_play = min(max(self._ref_play, self._Fg - b), self._Fg + b)
            Fg_r = self._ref_gain * self._ref_play
            Fg_r = _quantize(Fg_r, ref.Fg_resolution_N) if imperf else Fg_r
            if not 0.0 <= Fg_r <= ref.Fg_max_N:
                Fg_r = min(max(Fg_r, 0.0), ref.Fg_max_N)
                flags |= Flags.FG_REF_SATURATED
            Fp_r = self._Fp
            if imperf:
                Fp_r = _quantize(Fp_r + ref.Fp_noise_N * rng.standard_normal(), ref.Fp_resolution_N)
            if abs(Fp_r) > ref.Fp_max_N:
                Fp_r = math.copysign(ref.Fp_max_N, Fp_r)
                flags |= Flags.FP_REF_SATURATED
        if self._cam_latest is None:
            fid, ct, ts = -1, math.nan, math.nan
            flags |= Flags.CAMERA_NO_FRAME
        else:
            fid, ct, ts = self._cam_latest
        return Measurement(
            time_s=self._k * self._h,
            seq=self._seq,
            Fd_N=Fd,
            ts_mm=ts,
            cam_frame_id=fid,
            cam_time_s=ct,
            dl_mm=dl,
            du_mm=du,
            Fg_ref_N=Fg_r,
            Fp_ref_N=Fp_r,
            u1_applied_mm_s=self._applied[0],
            u2_applied_mm_s=self._applied[1],
            flags=int(flags),
        )
