"""Inflow waveforms (time, flow rate) and the Womersley velocity profile for pulsatile cases.

A :class:`Waveform` is one cardiac cycle held as a truncated Fourier series,

    Q(t) = Re sum_{n=0}^{N} c_n exp(i n omega t),    omega = 2 pi / T,

(``c_0`` the cycle mean, real): a smooth, periodic curve that can be evaluated at any
time and whose harmonics are what the Womersley solution needs.

Womersley (1955, J. Physiol. 127:553) solved fully developed oscillatory flow in a
rigid straight pipe of radius R: the axial velocity of harmonic n, driven by a
pressure gradient oscillating at n omega, is proportional to

    f_n(xi) = 1 - J0(i^(3/2) alpha_n xi) / J0(i^(3/2) alpha_n),
    alpha_n = R sqrt(n omega / nu),   xi = r / R,

(J0 the Bessel function of the first kind, complex argument); n = 0 is Poiseuille's
1 - xi^2. Given the flow-rate harmonics Q_n, each shape is scaled to carry Q_n, so
``u(xi, t) = Re sum_n Q_n f_n(xi) exp(i n omega t) / integral(f_n dA)``.
:func:`womersley_profile` computes it on a discrete inlet with the scaling done on
the discrete faces, so the imposed flux is exactly Q(t) at every instant.

The default waveform
--------------------
:func:`default_ica_waveform` is a synthetic normal internal-carotid (ICA) waveform:
period 0.92 s (65 beats per minute), mean 4.8 mL/s (about 290 mL/min; normal ICA
flows measured by phase-contrast MRI are 4-5 mL/s, e.g. Ford et al. 2005, Physiol.
Meas. 26:477-488, "Characterization of volumetric flow rate waveforms in the normal
internal carotid and vertebral arteries"), with the qualitative shape those authors
describe for the ICA, a low-resistance bed: a sharp systolic peak (here 1.90 x mean
at 0.14 T), a dicrotic notch followed by a secondary wave (here 1.44 x mean at 0.41 T)
and forward diastolic flow decaying slowly (here 0.66 x mean at end-diastole), never
reversing.
It is built from four smooth pulses (below), not from the paper's tabulated
archetype, which vascmesh does not redistribute: pass the published table or a
patient's measurement as a waveform file (``read_waveform``) for a study.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vascmesh.errors import FormatError, WriteError

# Flow-rate units accepted by read_waveform and the CLI, in m^3/s.
FLOW_UNITS = {"m3/s": 1.0, "ml/s": 1e-6, "cm3/s": 1e-6, "ml/min": 1e-6 / 60.0, "l/min": 1e-3 / 60.0}

_SAMPLES = 512  # uniform resampling of a cycle before the FFT
_DEFAULT_HARMONICS = 25


def flow_unit_factor(unit: str) -> float:
    """Factor from ``unit`` (``m3/s``, ``ml/s``, ``cm3/s``, ``ml/min``, ``l/min``; any case) to m^3/s.

    Raises
    ------
    WriteError
        Unknown unit.
    """
    key = unit.strip().lower().replace(" ", "")
    if key not in FLOW_UNITS:
        raise WriteError(f"unknown flow-rate unit {unit!r} (use one of {', '.join(FLOW_UNITS)})")
    return FLOW_UNITS[key]


@dataclass(frozen=True)
class Waveform:
    """One periodic cycle of an inflow waveform, as Fourier harmonics.

    Attributes
    ----------
    period_s : cycle length T, s.
    harmonics : (N + 1,) complex coefficients c_n, m^3/s: Q(t) = Re sum c_n exp(i n 2 pi t / T).
    source : where it came from (a file name or ``"default ICA"``), for case READMEs.
    """

    period_s: float
    harmonics: np.ndarray
    source: str = ""

    def __post_init__(self):
        if not np.isfinite(self.period_s) or self.period_s <= 0:
            raise WriteError(f"waveform period must be positive, got {self.period_s}")
        c = np.asarray(self.harmonics, dtype=np.complex128)
        if c.ndim != 1 or c.size < 1 or not np.all(np.isfinite(c)):
            raise WriteError("waveform harmonics must be a non-empty finite 1-D array")
        c = c.copy()
        c[0] = c[0].real
        c.setflags(write=False)
        object.__setattr__(self, "harmonics", c)

    @property
    def mean(self) -> float:
        """Cycle-averaged flow rate, m^3/s."""
        return float(self.harmonics[0].real)

    @property
    def omega(self) -> float:
        """Fundamental angular frequency 2 pi / T, rad/s."""
        return 2.0 * np.pi / self.period_s

    def flow(self, t) -> np.ndarray:
        """Q(t), m^3/s, at times ``t`` (s; any shape, periodic)."""
        t = np.asarray(t, dtype=np.float64)
        n = np.arange(self.harmonics.size)
        phase = np.exp(1j * self.omega * np.multiply.outer(t, n))
        return (phase @ self.harmonics).real

    def scaled(self, mean_m3s: float) -> "Waveform":
        """The same shape with cycle mean ``mean_m3s`` (m^3/s).

        Raises
        ------
        WriteError
            The waveform's own mean is not positive (its shape cannot carry a mean flow).
        """
        if self.mean <= 0:
            raise WriteError(f"waveform {self.source}: mean flow {self.mean:g} m3/s is not positive, "
                             "so it cannot be scaled to a mean flow rate")
        return Waveform(self.period_s, self.harmonics * (mean_m3s / self.mean), self.source)

    def samples(self, n: int = 100) -> tuple[np.ndarray, np.ndarray]:
        """``n`` uniform samples of one cycle: (times (n,) s, flow (n,) m^3/s), t in [0, T)."""
        t = np.arange(n) * (self.period_s / n)
        return t, self.flow(t)


def waveform_from_samples(times, flow_m3s, n_harmonics: int | None = _DEFAULT_HARMONICS,
                          period_s: float | None = None, source: str = "") -> Waveform:
    """Fourier waveform of one cycle sampled at ``times`` (s) with flow rates ``flow_m3s`` (m^3/s).

    The samples are interpolated linearly (periodically) onto 512 uniform points and
    transformed; harmonics above ``n_harmonics`` (and above the Nyquist limit of the
    given samples) are dropped, which smooths measurement noise.

    Parameters
    ----------
    times : (m,) increasing sample times, s (m >= 4).
    flow_m3s : (m,) flow rates, m^3/s.
    n_harmonics : most harmonics kept (default 25); None keeps all the samples resolve.
    period_s : cycle length; default: ``times[-1] - times[0]`` when the last sample
        repeats the first (the cycle is closed), else that span plus one mean sample
        spacing.
    source : a label for READMEs.

    Raises
    ------
    WriteError
        Too few samples, times not increasing, non-finite values, or a period shorter
        than the samples span.
    """
    t = np.asarray(times, dtype=np.float64).ravel()
    q = np.asarray(flow_m3s, dtype=np.float64).ravel()
    if t.size != q.size or t.size < 4:
        raise WriteError(f"waveform {source}: need at least 4 (time, flow) samples, got {t.size}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
        raise WriteError(f"waveform {source}: times and flow rates must be finite")
    if np.any(np.diff(t) <= 0):
        raise WriteError(f"waveform {source}: times must increase strictly")
    span = t[-1] - t[0]
    closed = abs(q[-1] - q[0]) <= 1e-9 * max(np.abs(q).max(), 1e-300)
    if period_s is None:
        period_s = span if closed else span + span / (t.size - 1)
    if period_s < span * (1 - 1e-12) or (not closed and period_s <= span):
        raise WriteError(f"waveform {source}: period {period_s:g} s is shorter than the samples span {span:g} s")
    t0 = t[0]
    # Periodic linear interpolation onto a uniform grid (the closing segment joins the last
    # sample to the first one, one period later).
    tt = np.append(t - t0, period_s)
    qq = np.append(q, q[0])
    grid = np.arange(_SAMPLES) * (period_s / _SAMPLES)
    values = np.interp(grid, tt, qq)
    spectrum = np.fft.rfft(values) / _SAMPLES
    keep = t.size // 2 if n_harmonics is None else min(int(n_harmonics), t.size // 2)
    keep = max(1, min(keep, spectrum.size - 1))
    c = spectrum[:keep + 1].copy()
    c[1:] *= 2.0
    # Shift the time origin back to t0: Q(t) = Re sum c_n exp(i n w (t - t0)).
    c *= np.exp(-1j * (2 * np.pi / period_s) * np.arange(keep + 1) * t0)
    return Waveform(float(period_s), c, source)


def read_waveform(path, unit: str = "ml/s", n_harmonics: int | None = _DEFAULT_HARMONICS,
                  period_s: float | None = None) -> Waveform:
    """Read a waveform file: one cycle as two columns, time (s) and flow rate (``unit``).

    Columns are separated by whitespace, commas or semicolons; ``#`` starts a comment;
    a first line that is not numeric (a header) is skipped. See
    :func:`waveform_from_samples` for the period and the smoothing.

    Raises
    ------
    FormatError
        The file is missing, has a row that is not two numbers (named by line), or too
        few rows.
    WriteError
        Unknown unit, or samples that do not make a cycle.
    """
    path = Path(path)
    factor = flow_unit_factor(unit)
    from vascmesh.io._files import read_text

    # a regular file of bounded size (a FIFO would block forever)
    text = read_text(path, lambda p, message: FormatError(f"{p}: cannot read the waveform ({message})"))
    rows = []
    first_data = True
    for number, line in enumerate(text.splitlines(), start=1):
        body = line.split("#", 1)[0].replace(",", " ").replace(";", " ").split()
        if not body:
            continue
        try:
            values = [float(v) for v in body]
        except ValueError:
            if first_data and not rows:
                first_data = False
                continue  # a header line
            raise FormatError(f"{path}:{number}: expected two numbers (time, flow rate), got {line.strip()!r}") \
                from None
        if len(values) != 2:
            raise FormatError(f"{path}:{number}: expected two columns (time, flow rate), got {len(values)}")
        rows.append(values)
        first_data = False
    if len(rows) < 4:
        raise FormatError(f"{path}: a waveform needs at least 4 rows (time, flow rate), found {len(rows)}")
    data = np.array(rows)
    return waveform_from_samples(data[:, 0], data[:, 1] * factor, n_harmonics, period_s, source=path.name)


def _pulse(s: np.ndarray, centre: float, width: float) -> np.ndarray:
    """A periodic smooth pulse on the unit cycle (von Mises shape), peak 1 at ``centre``."""
    kappa = 1.0 / (2 * np.pi * width) ** 2
    return np.exp(kappa * (np.cos(2 * np.pi * (s - centre)) - 1.0))


def default_ica_waveform(mean_m3s: float = 4.8e-6, period_s: float = 0.92) -> Waveform:
    """The default internal-carotid waveform (see the module docstring), scaled to ``mean_m3s``.

    Shape on the unit cycle s = t / T: a diastolic baseline decaying through the cycle,
    a systolic pulse at s = 0.14, a notch at s = 0.33 and a secondary wave at s = 0.40,
    normalised to mean 1: peak 1.90 x mean at s = 0.14, notch 0.90 at 0.32, secondary
    wave 1.44 at 0.41, end-diastole 0.66 (25 harmonics).
    """
    s = np.arange(_SAMPLES) / _SAMPLES
    # Diastolic runoff: highest after the secondary wave, falling to end-diastole.
    baseline = 0.38 + 0.45 * _pulse(s, 0.45, 0.15)
    shape = (baseline + 0.75 * _pulse(s, 0.14, 0.035) - 0.14 * _pulse(s, 0.33, 0.025)
             + 0.12 * _pulse(s, 0.40, 0.04))
    shape /= shape.mean()
    t = s * period_s
    wave = waveform_from_samples(t, shape * mean_m3s, n_harmonics=_DEFAULT_HARMONICS, period_s=period_s,
                                 source="default ICA (vascmesh.export.waveform)")
    return wave


# ----------------------------------------------------------------------------
# Womersley
# ----------------------------------------------------------------------------

def womersley_shapes(xi: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Womersley velocity shapes f_n(xi) = 1 - J0(i^(3/2) alpha_n xi) / J0(i^(3/2) alpha_n).

    Parameters
    ----------
    xi : (m,) radial positions r / R in [0, 1].
    alpha : (k,) Womersley numbers alpha_n (> 0); a zero gives Poiseuille's 1 - xi^2.

    Returns
    -------
    (k, m) complex shapes. J0 is evaluated exponentially scaled (scipy ``jve``), so
    large alpha does not overflow.
    """
    from scipy.special import jve

    xi = np.asarray(xi, dtype=np.float64)
    alpha = np.asarray(alpha, dtype=np.float64)
    out = np.empty((alpha.size, xi.size), dtype=np.complex128)
    steady = alpha <= 0
    out[steady] = (1.0 - xi**2)[None, :]
    if (~steady).any():
        z = (1j ** 1.5) * alpha[~steady]  # i^(3/2) alpha
        zx = np.multiply.outer(z, xi)
        # jve(v, z) = jv(v, z) exp(-|Im z|): restore the ratio of the scales.
        ratio = jve(0, zx) / jve(0, z)[:, None] * np.exp(np.abs(zx.imag) - np.abs(z.imag)[:, None])
        out[~steady] = 1.0 - ratio
    return out


def womersley_profile(xi: np.ndarray, areas_m2: np.ndarray, waveform: Waveform, radius_m: float,
                      nu_m2s: float, times: np.ndarray) -> np.ndarray:
    """Axial speed (m/s) on a discrete circular inlet at ``times``: the Womersley solution.

    Parameters
    ----------
    xi : (m,) face-centre distance from the inlet centre / R.
    areas_m2 : (m,) face areas, m^2.
    waveform : the flow rate Q(t) through this inlet.
    radius_m : pipe radius R, m.
    nu_m2s : kinematic viscosity, m^2/s.
    times : (k,) times, s.

    Returns
    -------
    (k, m) axial speeds. Each harmonic's shape is scaled by its discrete flux
    sum(f_n A), so sum(u A) equals Q(t) to rounding at every time.
    """
    n = np.arange(waveform.harmonics.size)
    alpha = radius_m * np.sqrt(n * waveform.omega / nu_m2s)
    shapes = womersley_shapes(xi, alpha)  # (N+1, m)
    flux = shapes @ np.asarray(areas_m2, dtype=np.float64)  # (N+1,)
    coefficients = waveform.harmonics / flux  # velocity per unit shape
    phase = np.exp(1j * waveform.omega * np.multiply.outer(np.asarray(times, dtype=np.float64), n))
    return ((phase * coefficients[None, :]) @ shapes).real


def womersley_number(radius_m: float, period_s: float, nu_m2s: float) -> float:
    """alpha = R sqrt(omega / nu) of the fundamental."""
    return float(radius_m * np.sqrt(2 * np.pi / period_s / nu_m2s))
