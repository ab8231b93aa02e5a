"""Identification of the crane from its own motion (`cranegw commission`, issue 27): pure fits on sampled data.

Every function takes the samples (times in s, positions in m, angles in rad, forces in N) and returns the
identified values with their 95 % confidence half-widths; none reads a clock or keeps state. The gateway's
commissioning room (`cranegw.gateway.commission`) collects the samples from its ticks and calls them.

- `at_rest`: the swing sensor's zero offset (its mean with the payload hanging still) and the noise of the
  swing sensor and the encoder (from successive differences, which a slow residual swing does not inflate).
- `fit_swing`: a free oscillation θ(t) = c + e^(−σ·t)·(a·cos ω_d·t + b·sin ω_d·t), the FFT's peak refined by
  Gauss–Newton (variable projection on c, a, b): ω_n = √(σ² + ω_d²) (corrected to small amplitude by the
  pendulum's 1 + A²/16), the damping ratio ζ = σ/ω_n and the effective pendulum length l_eff = g/ω_n² (rope,
  hook and rigging together).
- `fit_drive`: the trolley's equation of motion with the pendulum's eliminated,

      F − fr(ẋ) = M·ẍ + m·(ẍ·sin²θ − g·sin θ·cos θ),   fr(ẋ) = fr0·tanh(ẋ/ξ) − kr·|ẋ|·ẋ,

  linear in (M, m, fr0, kr) at a given ξ, by least squares over constant-velocity segments at several speeds in
  both directions (fr0, kr) and the acceleration segments between them (M + m; m from the swing's reaction on
  the trolley, the g·sin θ·cos θ term). Every signal goes through one Gaussian smoothing first, which the
  equation commutes with (the accelerations are the second derivative of the smoothed position); samples
  slower than `min_speed_xi`·ξ are left out, where tanh(ẋ/ξ) is steep and the smoothed speed would not do.
- `second_mode`: a second frequency in the swing's spectrum (a double pendulum), where there is one.
- `fit_pendulum_length`: l_eff from the pendulum's own equation, l·θ̈ + c·θ̇ = −(ẍ·cos θ + g·sin θ), by least
  squares over the same swing with the trolley's measured motion in it: a trolley that a slow loop holds moves
  with the swing and shifts the free oscillation's frequency, never this.
- `fit_rope_offset`: with a hoist, l_eff = l_hoist + offset at three or more hoist positions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

Z95 = 1.96     # the normal quantile of a two-sided 95 % interval


@dataclass(frozen=True)
class Estimate:
    """An identified value and the half-width of its 95 % confidence interval (same unit)."""

    value: float
    ci95: float

    @property
    def relative_ci(self) -> float:
        """The half-width as a fraction of |value| (inf for a zero value)."""
        return self.ci95 / abs(self.value) if self.value else math.inf


@dataclass(frozen=True)
class RestFit:
    swing_offset_rad: Estimate
    swing_noise_rad: float       # standard deviation of one reading
    position_noise_m: float
    samples: int


@dataclass(frozen=True)
class SwingFit:
    omega_n_rad_s: Estimate      # the undamped natural frequency √(σ² + ω_d²)
    damping_ratio: Estimate
    rope_length_m: Estimate      # l_eff = g/ω_n²
    amplitude_rad: float         # at the start of the record
    residual_rms_rad: float
    samples: int
    decay_per_s: float = 0.0     # σ and ω_d of the fit θ = c + e^(−σ·t)·(a·cos ω_d·t + b·sin ω_d·t)
    omega_d_rad_s: float = 0.0


@dataclass(frozen=True)
class DriveFit:
    trolley_mass_kg: Estimate
    payload_mass_kg: Estimate
    total_mass_kg: Estimate      # M + m, with the covariance of both
    friction_coulomb_n: Estimate
    friction_kr_n_s2_m2: Estimate
    friction_xi_m_s: float       # the ξ the fit used (not identified: the segments run far above it)
    residual_rms_n: float
    samples: int
    # per segment, (speed m/s, friction N) at steady speed: the force with the fitted inertia and swing taken off
    friction_points: tuple[tuple[float, float], ...] = ()


class IdentificationError(ValueError):
    """The data cannot give the value asked for (too few samples, no motion, no oscillation)."""


def _array(values: Sequence[float], what: str, minimum: int) -> np.ndarray:
    out = np.asarray(values, dtype=float)
    if out.ndim != 1 or len(out) < minimum:
        raise IdentificationError(f"{what}: at least {minimum} samples needed, got {len(out)}")
    if not np.all(np.isfinite(out)):
        raise IdentificationError(f"{what}: samples must be finite")
    return out


def at_rest(swing_angles_rad: Sequence[float], positions_m: Sequence[float]) -> RestFit:
    """The swing sensor's zero offset, its noise and the encoder's, from samples with the crane at rest."""
    theta = _array(swing_angles_rad, "at rest: swing angles", 20)
    x = _array(positions_m, "at rest: positions", 20)
    n = len(theta)
    # the difference of two independent readings has twice the variance of one
    swing_noise = float(np.std(np.diff(theta)) / math.sqrt(2.0))
    position_noise = float(np.std(np.diff(x)) / math.sqrt(2.0))
    # the mean's uncertainty: the noise over n readings, and a slow residual swing (what the spread holds beyond
    # the noise), counted as one independent value per second of 200 readings
    slow = max(0.0, float(np.var(theta)) - swing_noise ** 2)
    ci = Z95 * math.sqrt(swing_noise ** 2 / n + slow / max(1.0, n / 200.0))
    return RestFit(Estimate(float(np.mean(theta)), ci), swing_noise, position_noise, n)


def _damped_basis(t: np.ndarray, sigma: float, omega: float) -> np.ndarray:
    decay = np.exp(-sigma * t)
    return np.column_stack([np.ones_like(t), decay * np.cos(omega * t), decay * np.sin(omega * t)])


def _project(t: np.ndarray, y: np.ndarray, sigma: float, omega: float) -> tuple[np.ndarray, np.ndarray]:
    basis = _damped_basis(t, sigma, omega)
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return coef, y - basis @ coef


def spectrum_peak_rad_s(times_s: Sequence[float], values: Sequence[float], lowest_rad_s: float = 0.0) -> float:
    """The angular frequency (rad/s) of the largest peak of the spectrum above `lowest_rad_s`, interpolated
    between bins (a Hann window, zero-padded eightfold)."""
    t = _array(times_s, "spectrum: times", 16)
    y = _array(values, "spectrum: values", 16)
    step = float(np.median(np.diff(t)))
    y = (y - y.mean()) * np.hanning(len(y))
    n = 8 * len(y)
    power = np.abs(np.fft.rfft(y, n))
    freqs = np.fft.rfftfreq(n, step) * 2.0 * math.pi
    power[freqs <= lowest_rad_s] = 0.0
    k = int(np.argmax(power[1:-1])) + 1
    if power[k] == 0.0:
        raise IdentificationError("spectrum: no peak above the lowest frequency")
    a, b, c = np.log(power[k - 1:k + 2] + 1e-300)
    shift = 0.5 * (a - c) / (a - 2.0 * b + c) if a - 2.0 * b + c < 0 else 0.0
    return float(freqs[k] + shift * (freqs[1] - freqs[0]))


def second_mode(times_s: Sequence[float], swing_angles_rad: Sequence[float], primary: SwingFit,
                floor_factor: float = 10.0) -> tuple[float, float] | None:
    """A second swing frequency (a double pendulum: the hook and the load on its rigging) where the spectrum
    shows one: the largest peak of what the primary's fit leaves, above 1.2·ω1, standing `floor_factor` times
    above that spectrum's median: (ω2 rad/s, its amplitude relative to the primary's); None when there is none."""
    t = _array(times_s, "second mode: times", 64)
    y = _array(swing_angles_rad, "second mode: angles", len(t))
    t = t - t[0]
    _, residual = _project(t, y, primary.decay_per_s, primary.omega_d_rad_s)
    step = float(np.median(np.diff(t)))
    n = 8 * len(y)
    amplitude = np.abs(np.fft.rfft(residual * np.hanning(len(y)), n)) * 4.0 / len(y)   # a sinusoid's amplitude
    freqs = np.fft.rfftfreq(n, step) * 2.0 * math.pi
    band = amplitude[freqs > 1.2 * primary.omega_n_rad_s.value]
    if len(band) == 0:
        return None
    k = int(np.argmax(band))
    if band[k] < floor_factor * float(np.median(band)):
        return None
    omega = spectrum_peak_rad_s(t, residual, lowest_rad_s=1.2 * primary.omega_n_rad_s.value)
    return omega, float(band[k]) / primary.amplitude_rad


def fit_swing(times_s: Sequence[float], swing_angles_rad: Sequence[float], gravity_m_s2: float) -> SwingFit:
    """The free oscillation's ω_n, damping ratio and l_eff = g/ω_n² (see the module's docstring)."""
    t = _array(times_s, "swing: times", 50)
    y = _array(swing_angles_rad, "swing: angles", len(t))
    t = t - t[0]
    duration = t[-1]
    omega = spectrum_peak_rad_s(t, y, lowest_rad_s=2.0 * math.pi / duration)
    if omega * duration < 2.0 * 2.0 * math.pi:
        raise IdentificationError(f"swing: {duration:.1f} s hold fewer than two periods at {omega:.3f} rad/s")
    sigma = 0.0
    for _ in range(50):
        _, r = _project(t, y, sigma, omega)
        hs, hw = 1e-6 + 1e-4 * abs(sigma), 1e-6 * omega
        js = (_project(t, y, sigma + hs, omega)[1] - r) / hs
        jw = (_project(t, y, sigma, omega + hw)[1] - r) / hw
        jac = np.column_stack([js, jw])
        step, *_ = np.linalg.lstsq(jac, -r, rcond=None)
        sigma, omega = sigma + float(step[0]), omega + float(step[1])
        if abs(step[1]) < 1e-10 * omega and abs(step[0]) < 1e-10 * omega:
            break
    coef, r = _project(t, y, sigma, omega)
    _, a, b = coef
    decay = np.exp(-sigma * t)
    cos, sin = np.cos(omega * t), np.sin(omega * t)
    oscillation = decay * (a * cos + b * sin)
    full = np.column_stack([np.ones_like(t), decay * cos, decay * sin, -t * oscillation,
                            decay * t * (-a * sin + b * cos)])
    dof = max(1, len(t) - 5)
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.pinv(full.T @ full)
    var_sigma, var_omega, cov_sw = cov[3, 3], cov[4, 4], cov[3, 4]
    # a pendulum's frequency falls with its amplitude A: ω(A) = ω0·(1 − A²/16 + …), at the record's mean amplitude
    amplitude = float(math.hypot(a, b))
    mean_amplitude = amplitude * float(np.mean(decay))
    omega_n = math.hypot(sigma, omega) * (1.0 + mean_amplitude ** 2 / 16.0)
    # gradients of ω_n and ζ = σ/ω_n with respect to (σ, ω_d)
    gn = np.array([sigma / omega_n, omega / omega_n])
    gz = np.array([omega * omega / omega_n ** 3, -sigma * omega / omega_n ** 3])
    sub = np.array([[var_sigma, cov_sw], [cov_sw, var_omega]])
    sd_n = math.sqrt(max(0.0, float(gn @ sub @ gn)))
    sd_z = math.sqrt(max(0.0, float(gz @ sub @ gz)))
    length = gravity_m_s2 / omega_n ** 2
    return SwingFit(Estimate(omega_n, Z95 * sd_n), Estimate(sigma / omega_n, Z95 * sd_z),
                    Estimate(length, Z95 * 2.0 * length * sd_n / omega_n), amplitude,
                    math.sqrt(float(r @ r) / len(t)), len(t), sigma, omega)


def gaussian_smooth(values: np.ndarray, sigma_samples: float) -> np.ndarray:
    """`values` convolved with a normalised Gaussian of `sigma_samples` (edges: the signal held)."""
    half = max(1, math.ceil(4.0 * sigma_samples))
    k = np.arange(-half, half + 1, dtype=float)
    kernel = np.exp(-0.5 * (k / sigma_samples) ** 2)
    kernel /= kernel.sum()
    padded = np.concatenate([np.full(half, values[0]), values, np.full(half, values[-1])])
    return np.convolve(padded, kernel, mode="valid")


def fit_drive(period_s: float, segments: Sequence[tuple[Sequence[float], Sequence[float], Sequence[float]]],
              gravity_m_s2: float, friction_xi_m_s: float, smoothing_s: float = 0.04,
              min_speed_xi: float = 5.0, steady_accel_m_s2: float = 0.02) -> DriveFit:
    """(M, m, fr0, kr) from `segments` of samples taken every `period_s`: each (positions m, forces N,
    swing angles rad, the sensor's zero taken off), the force of sample k held until sample k + 1."""
    rows, rhs, steady = [], [], []
    sigma = smoothing_s / period_s
    edge = math.ceil(4.0 * sigma) + 2
    for positions, forces, angles in segments:
        x = _array(positions, "drive: positions", 2 * edge + 10)
        f = _array(forces, "drive: forces", len(x))
        th = _array(angles, "drive: swing angles", len(x))
        if not len(x) == len(f) == len(th):
            raise IdentificationError("drive: positions, forces and swing angles differ in length")
        # the force held from sample k to k + 1 acts, on average, half a period later than sample k
        f = np.concatenate([[f[0]], 0.5 * (f[1:] + f[:-1])])
        xs = gaussian_smooth(x, sigma)
        v = np.gradient(xs, period_s)
        a = np.gradient(v, period_s)
        fs = gaussian_smooth(f, sigma)
        s, c = np.sin(th), np.cos(th)
        swing = gaussian_smooth(-gravity_m_s2 * s * c, sigma) + a * gaussian_smooth(s * s, sigma)
        keep = slice(edge, len(x) - edge)
        v, a, fs, swing = v[keep], a[keep], fs[keep], swing[keep]
        moving = np.abs(v) > min_speed_xi * friction_xi_m_s
        rows.append(np.column_stack([a, swing, np.tanh(v / friction_xi_m_s), -np.abs(v) * v])[moving])
        rhs.append(fs[moving])
        steady.append((v[moving], (np.abs(a) < steady_accel_m_s2)[moving]))
    if not rows:
        raise IdentificationError("drive: no segments")
    design, target = np.vstack(rows), np.concatenate(rhs)
    if len(target) < 50:
        raise IdentificationError(f"drive: only {len(target)} samples moving faster than {min_speed_xi:g}·ξ")
    speeds = design[:, 2]
    if not (np.any(speeds > 0.5) and np.any(speeds < -0.5)):
        raise IdentificationError("drive: the friction fit needs segments in both directions")
    # the regressors differ by orders of magnitude (m/s², N): scale the columns, then undo the scaling
    scale = np.sqrt(np.mean(design ** 2, axis=0))
    if np.any(scale == 0.0):
        raise IdentificationError("drive: a regressor is zero throughout (no acceleration, swing or motion)")
    coef, *_ = np.linalg.lstsq(design / scale, target, rcond=None)
    coef = coef / scale
    residual = target - design @ coef
    dof = max(1, len(target) - design.shape[1])
    # successive samples of smoothed signals are not independent: count one sample per smoothing width
    correlated = max(1.0, math.sqrt(2.0 * math.pi) * sigma)
    cov = float(residual @ residual) / dof * np.linalg.pinv(design.T @ design) * correlated
    sd = np.sqrt(np.maximum(0.0, np.diag(cov)))
    total_sd = math.sqrt(max(0.0, cov[0, 0] + cov[1, 1] + 2.0 * cov[0, 1]))
    trolley, payload, fr0, kr = (float(value) for value in coef)
    points = []
    for block, force, (speed, mask) in zip(rows, rhs, steady, strict=True):
        if np.any(mask):
            friction = force[mask] - block[mask][:, :2] @ coef[:2]
            points.append((float(np.mean(speed[mask])), float(np.mean(friction))))
    return DriveFit(Estimate(trolley, Z95 * sd[0]), Estimate(payload, Z95 * sd[1]),
                    Estimate(trolley + payload, Z95 * total_sd), Estimate(fr0, Z95 * sd[2]),
                    Estimate(kr, Z95 * sd[3]), friction_xi_m_s, math.sqrt(float(residual @ residual) / len(target)),
                    len(target), tuple(points))


def fit_pendulum_length(period_s: float, positions_m: Sequence[float], swing_angles_rad: Sequence[float],
                        gravity_m_s2: float, smoothing_s: float = 0.04) -> Estimate:
    """l_eff (m) from the pendulum's own equation θ̈ = −(ẍ·cos θ + g·sin θ)/l − (c/l)·θ̇ by least squares, on samples
    taken every `period_s`: exact whatever the trolley does meanwhile. A trolley held by a slow position loop
    moves with the swing, which shifts the free oscillation's frequency away from √(g/l)."""
    x = _array(positions_m, "pendulum: positions", 100)
    th = _array(swing_angles_rad, "pendulum: swing angles", len(x))
    if len(th) != len(x):
        raise IdentificationError("pendulum: one swing angle per position")
    sigma = smoothing_s / period_s
    edge = math.ceil(4.0 * sigma) + 2
    xs, ts = gaussian_smooth(x, sigma), gaussian_smooth(th, sigma)
    x_acc = np.gradient(np.gradient(xs, period_s), period_s)
    rate = np.gradient(ts, period_s)
    th_acc = np.gradient(rate, period_s)
    drive = -(x_acc * gaussian_smooth(np.cos(th), sigma) + gravity_m_s2 * gaussian_smooth(np.sin(th), sigma))
    keep = slice(edge, len(x) - edge)
    # θ̈ on the right: it carries the noise (a second derivative of the sensor), which in a regressor would bias
    # the slope towards zero; the pendulum's drive is smooth. θ̈ = k·drive − (c/l)·θ̇ with k = 1/l.
    design = np.column_stack([drive[keep], rate[keep]])
    target = th_acc[keep]
    scale = np.sqrt(np.mean(design ** 2, axis=0))
    if np.any(scale == 0.0):
        raise IdentificationError("pendulum: the payload does not swing")
    coef, *_ = np.linalg.lstsq(design / scale, target, rcond=None)
    coef = coef / scale
    residual = target - design @ coef
    dof = max(1, len(target) - 2)
    correlated = max(1.0, math.sqrt(2.0 * math.pi) * sigma)
    cov = float(residual @ residual) / dof * np.linalg.pinv(design.T @ design) * correlated
    inverse = float(coef[0])
    if inverse <= 0.0:
        raise IdentificationError("pendulum: the swing does not follow a pendulum's equation")
    return Estimate(1.0 / inverse, Z95 * math.sqrt(max(0.0, float(cov[0, 0]))) / inverse ** 2)


def fit_rope_offset(hoist_lengths_m: Sequence[float], effective_lengths_m: Sequence[float]) -> Estimate:
    """The hook-and-rigging offset (m) in l_eff = l_hoist + offset, from three or more hoist positions."""
    hoist = _array(hoist_lengths_m, "rope offset: hoist lengths", 3)
    effective = _array(effective_lengths_m, "rope offset: effective lengths", len(hoist))
    if len(hoist) != len(effective):
        raise IdentificationError("rope offset: one effective length per hoist length")
    differences = effective - hoist
    spread = float(np.std(differences, ddof=1))
    return Estimate(float(np.mean(differences)), Z95 * spread / math.sqrt(len(hoist)))
