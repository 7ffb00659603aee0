"""The four linear-system operations the simulation is built with, without importing scipy.signal.

``teleop run`` builds its plants (``sim_backends.plant``), checks its loops' stability
(``teleop.stability``) and designs its force sensors' filters (``sim_backends.force_sensor``) with
four functions of scipy.signal. Importing scipy.signal costs 0.7-0.85 s (scipy 1.17: its
array-API backend layer rewrites docstrings at import, and its peak finding imports scipy.stats),
more than everything else a run imports. These are those four, written from their definitions:

- :func:`tf2ss`: a transfer function in controller canonical form (``scipy.signal.tf2ss``);
- :func:`zoh`: its zero-order-hold sampling, the matrix exponential of the augmented matrix
  ``[[A, B], [0, 0]] dt`` (``scipy.signal.cont2discrete(..., method="zoh")``);
- :func:`butter_lowpass_sos`: a digital Butterworth low-pass in second-order sections
  (``scipy.signal.butter(order, cutoff, fs=..., output="sos")``);
- :func:`sosfilt_zi`: the sections' state at rest under a unit step (``scipy.signal.sosfilt_zi``).

Each follows scipy 1.17's own source step by step, with the same numpy operations in the same
order (``scipy.linalg.expm``, ``numpy.linalg.solve``, ``numpy.convolve``, ``numpy.tan`` ...), so
that its results are bit-identical to scipy.signal's, not merely close: the runs' metrics must not
move (tests/test_lti.py checks against scipy.signal). Where scipy would go on with a bad argument
(an order below 1, a cutoff that is not finite, a sampling step that is not positive) these raise
``ValueError`` naming it. Teleop-side code that is not on ``teleop run``'s path (tuning, plots,
the study) keeps using scipy.signal.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np
from scipy import linalg

#: numerator coefficients at most this large after dividing by the denominator's leading one are
#: taken for zeros and trimmed (scipy.signal.normalize's tolerance)
_NUMERATOR_ZERO_TOLERANCE = 1e-14


class BadCoefficients(UserWarning):
    """Leading numerator coefficients near zero were trimmed (``scipy.signal.BadCoefficients``)."""


def tf2ss(num: Sequence[float] | np.ndarray,
          den: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, C, D)`` of the single-input single-output ``num(s)/den(s)`` (coefficients in
    descending powers), in controller canonical form: the state holds ``U / den`` and its
    derivatives, highest first, so ``A``'s first row is ``-den[1:]`` (``den`` made monic) over a
    shifted identity, ``B = e_1``, ``C = num[1:] - num[0] den[1:]`` and ``D = num[0]`` (``num``
    padded to ``den``'s length). As scipy.signal.normalize does first: ``den``'s leading zeros
    are dropped, both are divided by ``den``'s leading coefficient, and the numerator's leading
    coefficients of magnitude <= 1e-14 are dropped with a :class:`BadCoefficients` warning."""
    num_arr = _coefficients(num, "num")
    den_arr = _coefficients(den, "den")
    if not np.any(den_arr != 0.0):
        raise ValueError(f"den must have a nonzero coefficient, got {den_arr.tolist()}")
    den_arr = den_arr[int(np.flatnonzero(den_arr != 0.0)[0]):]
    num_arr, den_arr = num_arr / den_arr[0], den_arr / den_arr[0]
    leading_zeros = 0
    for value in num_arr:
        if abs(value) > _NUMERATOR_ZERO_TOLERANCE:
            break
        leading_zeros += 1
    if leading_zeros > 0:
        warnings.warn("Badly conditioned filter coefficients (numerator): the results may be meaningless",
                      BadCoefficients, stacklevel=2)
        num_arr = num_arr[min(leading_zeros, len(num_arr) - 1):]  # at least one coefficient stays
    m, k = len(num_arr), len(den_arr)
    if m > k:
        raise ValueError(f"improper transfer function: num has degree {m - 1}, above den's {k - 1} "
                         "(num must not be longer than den, its leading zeros aside)")
    num_arr = np.hstack((np.zeros(k - m), num_arr))
    d = np.array([[num_arr[0]]])
    if k == 1:  # a static gain: one state that nothing reaches
        return np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), d
    a = np.vstack((-np.array([den_arr[1:]]), np.eye(k - 2, k - 1)))
    b = np.eye(k - 1, 1)
    c = np.array([num_arr[1:] - num_arr[0] * den_arr[1:]])
    return a, b, c, d


def zoh(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Ad, Bd)`` of ``x' = A x + B u`` sampled every ``dt_s`` with ``u`` held over the step:
    ``expm([[A, B], [0, 0]] dt_s) = [[Ad, Bd], [0, I]]``. ``C`` and ``D`` are unchanged."""
    a_arr = np.asarray(a, dtype=np.float64)
    b_arr = np.asarray(b, dtype=np.float64)
    if a_arr.ndim != 2 or a_arr.shape[0] != a_arr.shape[1]:
        raise ValueError(f"a must be a square matrix, got shape {a_arr.shape}")
    if b_arr.ndim != 2 or b_arr.shape[0] != a_arr.shape[0]:
        raise ValueError(f"b must be a matrix with a's {a_arr.shape[0]} rows, got shape {b_arr.shape}")
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be a positive finite number of seconds, got {dt_s!r}")
    n, inputs = b_arr.shape
    augmented = np.vstack((np.hstack((a_arr, b_arr)), np.zeros((inputs, n + inputs))))
    exponential = linalg.expm(dt_s * augmented)[:n, :]
    return exponential[:, :n], exponential[:, n:]


def butter_lowpass_sos(order: int, cutoff_hz: float, sample_rate_hz: float) -> np.ndarray:
    """The digital Butterworth low-pass of ``order`` with its -3 dB point at ``cutoff_hz``, sampled
    at ``sample_rate_hz``, as second-order sections ``[b0, b1, b2, 1, a1, a2]`` (one row each).

    The analog prototype's poles ``-exp(i pi m / (2 order))``, ``m = 1 - order, 3 - order, ...,
    order - 1`` (the middle one exactly real), scaled to the cutoff pre-warped so that the bilinear
    transform ``z = (4 + s) / (4 - s)`` (sampling rate 2, the normalized one) puts it where it
    belongs: ``4 tan(pi cutoff / sample_rate)``. Every zero goes to ``z = -1`` (Nyquist), the gain
    is set for 1 at DC; the poles are paired into sections and each pole pair given the nearest
    zeros, the pair nearest the unit circle last, as ``scipy.signal.zpk2sos`` pairs them."""
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
        raise ValueError(f"order must be an integer >= 1, got {order!r}")
    if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0.0):
        raise ValueError(f"sample_rate_hz must be a positive finite number, got {sample_rate_hz!r}")
    if not math.isfinite(cutoff_hz):
        raise ValueError(f"cutoff_hz must be a finite number, got {cutoff_hz!r}")
    fs = float(sample_rate_hz)
    wn = np.asarray(cutoff_hz, dtype=np.float64) / (fs / 2)  # a 0-d array, as scipy's: np.tan's loop on it
    if wn <= 0.0:
        raise ValueError(f"cutoff_hz must be > 0 Hz, got {cutoff_hz!r}")
    if wn >= 1.0:
        raise ValueError(f"cutoff_hz ({cutoff_hz:g} Hz) must be below half of sample_rate_hz ({fs / 2:g} Hz, "
                         "the Nyquist frequency)")
    n = int(order)
    # analog prototype (scipy.signal.buttap): no zeros, unit gain
    m = np.arange(-n + 1, n, 2, dtype=np.float64)
    poles = -np.exp(1j * np.pi * m / (2 * n))
    zeros = np.asarray([], dtype=np.float64)
    gain = 1.0
    # pre-warping for the normalized sampling rate 2 (scipy.signal.iirfilter)
    normalized_fs = 2.0
    warped = float(2 * normalized_fs * np.tan(np.pi * wn / normalized_fs))
    # low-pass to the warped cutoff (scipy.signal.lp2lp_zpk)
    degree = poles.shape[0] - zeros.shape[0]
    zeros, poles, gain = warped * zeros, warped * poles, gain * warped**degree
    # bilinear transform (scipy.signal.bilinear_zpk): the zeros at infinity go to Nyquist
    fs2 = 2.0 * normalized_fs
    zeros_z = np.concatenate(((fs2 + zeros) / (fs2 - zeros), -np.ones(degree)))
    poles_z = (fs2 + poles) / (fs2 - poles)
    gain_z = gain * np.real(np.prod(fs2 - zeros) / np.prod(fs2 - poles))
    return _zpk2sos_nearest(zeros_z, poles_z, gain_z)


def sosfilt_zi(sos: np.ndarray) -> np.ndarray:
    """The state ``(n_sections, 2)`` of the sections ``sos`` in the direct form II transposed
    (what ``scipy.signal.sosfilt`` runs) at rest under a unit step: each section's ``zi`` solves
    ``zi = A zi + B`` (its companion matrix ``A``, ``B = b[1:] - a[1:] b[0]``), scaled by the DC
    gain of the sections before it, the step it sees at rest."""
    sos_arr = np.asarray(sos, dtype=np.float64)
    if sos_arr.ndim != 2 or sos_arr.shape[1] != 6 or sos_arr.shape[0] < 1:
        raise ValueError(f"sos must have shape (n_sections, 6) with n_sections >= 1, got {sos_arr.shape}")
    zi = np.empty((sos_arr.shape[0], 2), dtype=sos_arr.dtype)
    scale = 1.0
    for section in range(sos_arr.shape[0]):
        b = sos_arr[section, :3]
        a = sos_arr[section, 3:]
        zi[section, ...] = scale * _lfilter_zi(b, a, section)
        scale *= np.sum(b) / np.sum(a)  # the section's DC gain H(1): its output at rest
    return zi


# -- scipy.signal.zpk2sos, digital, pairing "nearest" ----------------------------------------------
def _zpk2sos_nearest(z: np.ndarray, p: np.ndarray, k: np.floating) -> np.ndarray:
    """Second-order sections of the digital ``(z, p, k)``: the pole nearest the unit circle
    (with its conjugate, or the next real pole) takes the last free section and the zeros nearest
    it, and so on inwards; the gain goes to the first section."""
    p = np.concatenate((p, np.zeros(max(len(z) - len(p), 0))))
    z = np.concatenate((z, np.zeros(max(len(p) - len(z), 0))))
    n_sections = (max(len(p), len(z)) + 1) // 2
    if len(p) % 2 == 1:  # an odd order: a pole and a zero at the origin complete the last pair
        p = np.concatenate((p, [0.0]))
        z = np.concatenate((z, [0.0]))
    z = np.concatenate(_cplxreal(z))
    p = np.concatenate(_cplxreal(p))
    gain = np.asarray(k)
    if not np.isreal(gain):
        raise ValueError(f"the gain must be real, got {gain}")
    gain = gain.real
    sos = np.zeros((n_sections, 6))
    for si in range(n_sections - 1, -1, -1):
        p1_idx = _idx_worst(p)
        p1 = p[p1_idx]
        p = np.delete(p, p1_idx)
        if np.isreal(p1) and np.isreal(p).sum() == 0:
            # the last real pole, alone
            z1_idx = _nearest_real_complex_idx(z, p1, "real")
            z1 = z[z1_idx]
            z = np.delete(z, z1_idx)
            sos[si] = _single_zpksos([z1, 0], [p1, 0])
        elif len(p) + 1 == len(z) and not np.isreal(p1) and np.isreal(p).sum() == 1 and np.isreal(z).sum() == 1:
            # one real pole and one real zero left: this complex pair must take a complex zero
            z1_idx = _nearest_real_complex_idx(z, p1, "complex")
            z1 = z[z1_idx]
            z = np.delete(z, z1_idx)
            sos[si] = _single_zpksos([z1, z1.conj()], [p1, p1.conj()])
        else:
            if np.isreal(p1):
                real_idx = np.flatnonzero(np.isreal(p))
                p2_idx = real_idx[_idx_worst(p[real_idx])]
                p2 = p[p2_idx]
                p = np.delete(p, p2_idx)
            else:
                p2 = p1.conj()
            if len(z) > 0:
                z1_idx = _nearest_real_complex_idx(z, p1, "any")
                z1 = z[z1_idx]
                z = np.delete(z, z1_idx)
                if not np.isreal(z1):
                    sos[si] = _single_zpksos([z1, z1.conj()], [p1, p2])
                elif len(z) > 0:
                    z2_idx = _nearest_real_complex_idx(z, p1, "real")
                    z2 = z[z2_idx]
                    z = np.delete(z, z2_idx)
                    sos[si] = _single_zpksos([z1, z2], [p1, p2])
                else:
                    sos[si] = _single_zpksos([z1], [p1, p2])
            else:
                sos[si] = _single_zpksos([], [p1, p2])
    assert len(p) == len(z) == 0  # every pole and zero is in a section
    sos[0][:3] *= gain
    return sos


def _idx_worst(p: np.ndarray) -> np.intp:
    """The pole nearest the unit circle (of a digital filter, the least damped)."""
    return np.argmin(np.abs(1 - np.abs(p)))


def _cplxreal(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(complex, real)``: one of each conjugate pair (positive imaginary part, the pair's
    inexactness averaged out) sorted by real part, and the real values (imaginary part within
    100 eps of the magnitude) sorted (scipy.signal's ``_cplxreal``)."""
    z = np.atleast_1d(z)
    if z.size == 0:
        return z, z
    tol = 100 * np.finfo((1.0 * z).dtype).eps
    z = z[np.lexsort((abs(z.imag), z.real))]
    real_indices = abs(z.imag) <= tol * abs(z)
    zr = z[real_indices].real
    if len(zr) == len(z):
        return np.array([]), zr
    z = z[~real_indices]
    zp = z[z.imag > 0]
    zn = z[z.imag < 0]
    if len(zp) != len(zn):
        raise ValueError("Array contains complex value with no matching conjugate.")
    # runs of (nearly) the same real part are sorted by imaginary part
    same_real = np.diff(zp.real) <= tol * abs(zp[:-1])
    diffs = np.diff(np.concatenate(([0], same_real, [0])))
    run_starts = np.nonzero(diffs > 0)[0]
    run_stops = np.nonzero(diffs < 0)[0]
    for i in range(len(run_starts)):
        start = run_starts[i]
        stop = run_stops[i] + 1
        for chunk in (zp[start:stop], zn[start:stop]):
            chunk[...] = chunk[np.lexsort([abs(chunk.imag)])]
    if any(abs(zp - zn.conj()) > tol * abs(zn)):
        raise ValueError("Array contains complex value with no matching conjugate.")
    return (zp + zn.conj()) / 2, zr


def _nearest_real_complex_idx(fro: np.ndarray, to: np.generic, which: str) -> np.intp:
    """Index of the value of ``fro`` nearest ``to`` (of the real ones, the complex ones, or any)."""
    order = np.argsort(np.abs(fro - to))
    if which == "any":
        return order[0]
    mask = np.isreal(fro[order])
    if which == "complex":
        mask = ~mask
    return order[np.nonzero(mask)[0][0]]


def _single_zpksos(z: list[object], p: list[object]) -> np.ndarray:
    """One section ``[b0, b1, b2, a0, a1, a2]`` from up to two zeros and poles, unit gain,
    coefficients aligned to the right (scipy.signal's ``_single_zpksos`` and ``zpk2tf``)."""
    sos = np.zeros(6)
    zeros, poles = np.atleast_1d(np.asarray(z)), np.atleast_1d(np.asarray(p))
    gain = np.atleast_1d(np.asarray(1, dtype=np.result_type(np.real(zeros), np.real(poles), 1)))
    if np.issubdtype(gain.dtype, np.integer):
        gain = gain.astype(np.float64)
    b = np.atleast_1d(np.multiply(gain, _poly(zeros)))
    a = np.atleast_1d(np.asarray(_poly(poles)))
    sos[3 - len(b):3] = b
    sos[6 - len(a):6] = a
    return sos


def _poly(roots: np.ndarray) -> np.ndarray:
    """The monic polynomial with these roots, by successive convolution with ``[1, -root]``; real
    when the roots come in exact conjugate pairs (scipy.signal's ``_polyutils.poly``)."""
    if roots.shape[0] == 0:
        return np.asarray(1.0, dtype=np.real(roots).dtype)
    coefficients = np.ones((1,), dtype=roots.dtype)
    one = np.ones_like(roots[0])
    for root in roots:
        coefficients = np.convolve(coefficients, np.stack((one, -root)), mode="full")
    if np.iscomplexobj(coefficients):
        as_complex = np.asarray(roots, dtype=np.complex128)
        if np.all(np.sort(np.imag(as_complex)) == np.sort(np.imag(np.conj(as_complex)))):
            coefficients = np.asarray(np.real(coefficients), copy=True)
    return coefficients


def _lfilter_zi(b: np.ndarray, a: np.ndarray, section: int) -> np.ndarray:
    """One section's state at rest under a unit step (scipy.signal.lfilter_zi)."""
    while a.shape[0] > 1 and a[0] == 0.0:
        a = a[1:]
    if a[0] == 0.0:
        raise ValueError(f"sos section {section}: its denominator (a0, a1, a2) has no nonzero coefficient")
    if a[0] != 1.0:
        b = b / a[0]
        a = a / a[0]
    n = max(a.shape[0], b.shape[0])
    if a.shape[0] < n:
        a = np.concatenate((a, np.zeros(n - a.shape[0], dtype=a.dtype)))
    elif b.shape[0] < n:
        b = np.concatenate((b, np.zeros(n - b.shape[0], dtype=b.dtype)))
    # the transposed companion matrix of a: its first column is -a[1:] / a[0]
    companion = np.zeros((n - 1, n - 1), dtype=(-a[1:] / (1.0 * a[0:1])).dtype)
    companion[0, :] = -a[1:] / (1.0 * a[0:1])
    companion[np.arange(1, n - 1), np.arange(0, n - 2)] = 1
    i_minus_a = np.eye(n - 1) - companion.T
    return np.linalg.solve(i_minus_a, b[1:] - a[1:] * b[0])


def _coefficients(values: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    """A 1-D float64 array of finite polynomial coefficients, or ValueError naming ``name``."""
    array = np.atleast_1d(np.asarray(values, dtype=np.float64))
    if array.ndim != 1 or array.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D sequence of coefficients, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must have finite coefficients, got {array.tolist()}")
    return array
