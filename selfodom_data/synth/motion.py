"""Varied car motion for the benchmark drives: speed and yaw-rate profiles with analytic derivatives.

:class:`ProfileTrajectory` is a :class:`~selfodom_data.synth.scene.Trajectory` whose forward speed ``v(t)``
and yaw rate ``omega(t)`` are sums of quintic smoothstep ramps (C2: acceleration and jerk are continuous
at the ramp ends), drawn by :func:`draw_profiles` from a :class:`MotionRegime`: plateaus of speed with
acceleration and braking phases between them, a stop, gentle curves and sharp corners (yaw rates up to
about 15 deg/s, lateral acceleration bounded). Heading ``psi(t) = integral of omega`` is closed form; the
position ``integral of v (cos psi, sin psi)`` is integrated numerically (6-point Gauss-Legendre on a 10 ms
grid, about 1e-12 m), so poses, velocity, acceleration and the IMU are exact to rounding.

Frames and units as in :mod:`selfodom_data.synth.scene` (road frame: x forward at t = 0, y left; metres,
seconds, radians). Unlike the gentle :class:`Trajectory`, the heading comes from ``psi`` and not from the
velocity direction, so it is defined while the car stands still.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from selfodom_data.synth.scene import Trajectory

__all__ = ["MotionRegime", "REGIMES", "Ramps", "ProfileTrajectory", "draw_profiles"]

LEAD_S = 12.0  # profile time before t = 0 (the world is built from a little before the first frame)
TAIL_S = 30.0  # profile time after the drive's end (the world extends ahead of the last frame)
_GRID_S = 0.01  # position integration grid
_GL_X, _GL_W = np.polynomial.legendre.leggauss(6)


# ----------------------------------------------------------------------------------------- ramps
def _step(u: np.ndarray) -> np.ndarray:
    """Quintic smoothstep S(u) = 10u^3 - 15u^4 + 6u^5 on [0, 1], 0 below, 1 above."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def _step_d(u: np.ndarray) -> np.ndarray:
    """S'(u) = 30 u^2 (1-u)^2 on [0, 1], 0 outside."""
    inside = (u > 0.0) & (u < 1.0)
    return np.where(inside, 30.0 * u * u * (1.0 - u) ** 2, 0.0)


def _step_int(u: np.ndarray) -> np.ndarray:
    """Integral of S from 0 to u: 2.5u^4 - 3u^5 + u^6 on [0, 1], 0 below, 0.5 + (u - 1) above."""
    uc = np.clip(u, 0.0, 1.0)
    inner = uc**4 * (2.5 + uc * (-3.0 + uc))
    return np.where(u > 1.0, 0.5 + (u - 1.0), inner)


@dataclass(frozen=True)
class Ramps:
    """``f(t) = base + sum_k delta_k S((t - start_k) / dur_k)``: a piecewise-smooth profile (value, first
    derivative and integral from 0 in closed form)."""

    base: float
    start: tuple[float, ...] = ()
    dur: tuple[float, ...] = ()
    delta: tuple[float, ...] = ()

    def _u(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        a, d, k = np.asarray(self.start), np.asarray(self.dur), np.asarray(self.delta)
        t = np.asarray(t, float)
        return (t[..., None] - a) / d, a, d, k

    def value(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)
        if not self.start:
            return np.full(t.shape, self.base)
        u, _, _, k = self._u(t)
        return self.base + (_step(u) * k).sum(-1)

    def rate(self, t: np.ndarray) -> np.ndarray:
        """df/dt."""
        t = np.asarray(t, float)
        if not self.start:
            return np.zeros(t.shape)
        u, _, d, k = self._u(t)
        return (_step_d(u) * k / d).sum(-1)

    def integral(self, t: np.ndarray) -> np.ndarray:
        """Integral of f from 0 to t (negative for t < 0)."""
        t = np.asarray(t, float)
        if not self.start:
            return self.base * t
        u, a, d, k = self._u(t)
        u0 = (0.0 - a) / d
        return self.base * t + (k * d * (_step_int(u) - _step_int(u0))).sum(-1)


# ----------------------------------------------------------------------------------------- regimes
@dataclass(frozen=True)
class MotionRegime:
    """How a drive's speed and turns are drawn (m/s, s, deg/s, m/s^2)."""

    name: str
    speed: tuple[float, float]  # plateau speeds drawn uniformly in this range
    hold: tuple[float, float] = (2.0, 6.0)  # plateau durations
    min_change: float = 2.0  # a new plateau differs from the last by at least this (m/s)
    accel: float = 2.0  # peak acceleration of a speed-up ramp
    brake: float = 3.0  # peak deceleration of a slow-down ramp
    stops: int = 1  # stops per drive (at 30-70 % of the drive)
    stop_hold: tuple[float, float] = (1.5, 3.0)
    straight: tuple[float, float] = (2.0, 7.0)  # straight stretches between turns
    corner_prob: float = 0.35  # a turn is a sharp corner (else a gentle curve)
    corner_angle: tuple[float, float] = (55.0, 90.0)
    corner_rate: tuple[float, float] = (11.0, 15.0)
    curve_angle: tuple[float, float] = (8.0, 30.0)
    curve_rate: tuple[float, float] = (2.5, 7.0)
    lateral: float = 2.5  # max lateral acceleration v * omega in a turn
    pitch_deg: tuple[float, float] = (0.4, 1.2)  # body pitch oscillation amplitude (gentle)


REGIMES: dict[str, MotionRegime] = {
    # training drives: the whole speed range (plateaus 3-14 m/s; ramps and the stop fill in the slow end)
    "wide": MotionRegime("wide", speed=(3.0, 14.0)),
    # held-out drives: slower urban driving inside the training range (median ~30 % below the training one)
    "urban": MotionRegime("urban", speed=(2.0, 9.0), hold=(2.0, 5.0), stops=1),
}


def _speed_profile(rng: np.random.Generator, regime: MotionRegime, duration: float) -> Ramps:
    t_end = duration + TAIL_S
    t = -LEAD_S
    v = float(rng.uniform(*regime.speed))
    base = v
    starts: list[float] = []
    durs: list[float] = []
    deltas: list[float] = []
    stop_at = sorted(float(rng.uniform(0.3, 0.7) * duration) for _ in range(regime.stops))

    def ramp(to: float) -> None:
        nonlocal t, v
        peak = regime.accel if to > v else regime.brake
        d = max(1.875 * abs(to - v) / peak, 0.5)  # S' peaks at 1.875 / dur
        starts.append(t)
        durs.append(d)
        deltas.append(to - v)
        t += d
        v = to

    def hold() -> None:  # a plateau, cut short where a stop begins (the braking starts at the stop time)
        nonlocal t
        h = float(rng.uniform(*regime.hold))
        t = min(t + h, max(t, stop_at[0])) if stop_at else t + h

    hold()
    while t < t_end:
        if stop_at and t >= stop_at[0]:
            stop_at.pop(0)
            ramp(0.0)
            t += float(rng.uniform(*regime.stop_hold))
            ramp(float(rng.uniform(regime.speed[0], 0.5 * (regime.speed[0] + regime.speed[1]))))
        else:
            for _ in range(100):
                to = float(rng.uniform(*regime.speed))
                if abs(to - v) >= regime.min_change:
                    break
            ramp(to)
        hold()
    return Ramps(base, tuple(starts), tuple(durs), tuple(deltas))


def _yaw_profile(rng: np.random.Generator, regime: MotionRegime, speed: Ramps, duration: float) -> Ramps:
    t_end = duration + TAIL_S
    t = -LEAD_S + float(rng.uniform(*regime.straight))
    starts: list[float] = []
    durs: list[float] = []
    deltas: list[float] = []
    last_sign = float(rng.choice([-1.0, 1.0]))
    while t < t_end:
        corner = bool(rng.uniform() < regime.corner_prob)
        angle = np.radians(rng.uniform(*(regime.corner_angle if corner else regime.curve_angle)))
        rate = np.radians(rng.uniform(*(regime.corner_rate if corner else regime.curve_rate)))
        ramp = float(rng.uniform(0.8, 1.5))
        sign = -last_sign if rng.uniform() < 0.7 else last_sign  # mostly alternate: no closed loops
        ts = np.linspace(t, t + angle / rate + ramp, 64)
        v = speed.value(ts)
        rate = min(rate, regime.lateral / max(float(v.max()), 1e-3))
        hold = angle / rate - ramp  # the turn's angle = rate * (hold + ramp)
        if float(v.min()) > 1.5 and hold >= 0.0 and rate >= np.radians(1.5):
            starts += [t, t + ramp + hold]
            durs += [ramp, ramp]
            deltas += [sign * rate, -sign * rate]
            last_sign = sign
            t += 2 * ramp + hold
        else:  # too slow (a stop) or too fast for this turn here: drive on straight
            t += 1.0
        t += float(rng.uniform(*regime.straight))
    return Ramps(0.0, tuple(starts), tuple(durs), tuple(deltas))


def draw_profiles(seed: int, regime: MotionRegime, duration: float) -> tuple[Ramps, Ramps]:
    """(speed m/s, yaw rate rad/s) profiles of a drive of ``duration`` s, deterministic from ``seed``."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 6151]))
    speed = _speed_profile(rng, regime, duration)
    return speed, _yaw_profile(rng, regime, speed, duration)


# ----------------------------------------------------------------------------------------- trajectory
class ProfileTrajectory(Trajectory):
    """A car that follows drawn speed and yaw-rate profiles (see the module docstring).

    The gentle :class:`Trajectory`'s height bumps and roll are kept; pitch oscillates with the regime's
    ``pitch_deg`` amplitude. ``duration`` (s) is the drive's length; the profiles run from ``-LEAD_S`` to
    ``duration + TAIL_S`` (constant speed, straight, outside).
    """

    varied = True  # make_world: project onto the polyline (the road turns by more than 90 degrees)

    def __init__(self, seed: int, regime: MotionRegime, duration: float, *, height: float = 0.93):
        super().__init__(seed, height=height)
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 104729]))
        self.a_p = float(np.radians(rng.uniform(*regime.pitch_deg)))
        self.regime = regime
        self.duration = float(duration)
        self.speed, self.yaw_rate = draw_profiles(seed, regime, duration)
        lo = -LEAD_S - 5.0
        hi = duration + TAIL_S + 5.0
        k0, k1 = int(np.floor(lo / _GRID_S)), int(np.ceil(hi / _GRID_S))
        self._k0 = k0
        nodes = np.arange(k0, k1 + 1) * _GRID_S
        seg = self._gl(nodes[:-1], np.full(len(nodes) - 1, _GRID_S))  # (n-1, 2) integrals per cell
        cum = np.concatenate([np.zeros((1, 2)), np.cumsum(seg, axis=0)])
        i0 = -k0  # node index of t = 0
        self._nodes = nodes
        self._cum = cum - cum[i0]  # position 0 at t = 0

    def _gl(self, a: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Integral of v (cos psi, sin psi) over [a, a + h] per element (6-point Gauss-Legendre)."""
        ts = a[:, None] + 0.5 * h[:, None] * (_GL_X[None] + 1.0)
        v = self.speed.value(ts)
        psi = self.yaw_rate.integral(ts)
        w = 0.5 * h[:, None] * _GL_W[None]
        return np.stack([(w * v * np.cos(psi)).sum(1), (w * v * np.sin(psi)).sum(1)], -1)

    def heading(self, t: np.ndarray) -> np.ndarray:
        """psi(t) (rad): the road-frame heading (0 at t = 0)."""
        return self.yaw_rate.integral(np.asarray(t, float))

    def road_xy(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        t = np.asarray(t, float)
        shape = t.shape
        tf = t.reshape(-1)
        j = np.clip(np.floor(tf / _GRID_S).astype(np.int64) - self._k0, 0, len(self._nodes) - 2)
        a = self._nodes[j]
        pos = self._cum[j] + self._gl(a, tf - a)
        v, dv = self.speed.value(tf), self.speed.rate(tf)
        psi, w = self.yaw_rate.integral(tf), self.yaw_rate.value(tf)
        c, s = np.cos(psi), np.sin(psi)
        out = (pos[:, 0], pos[:, 1], v * c, v * s, dv * c - v * w * s, dv * s + v * w * c)
        return tuple(x.reshape(shape) for x in out)

    def euler(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        yaw = self.yaw0 + self.heading(t)
        yaw = np.arctan2(np.sin(yaw), np.cos(yaw))
        roll = self.a_r * np.sin(self.w_r * t + self.p_r)
        pitch = self.a_p * np.sin(self.w_p * t + self.p_p)
        return roll, pitch, yaw

    def euler_rates(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        droll = self.a_r * self.w_r * np.cos(self.w_r * t + self.p_r)
        dpitch = self.a_p * self.w_p * np.cos(self.w_p * t + self.p_p)
        return droll, dpitch, self.yaw_rate.value(t)
