"""sim_backends.lti against scipy.signal itself: the same numbers, to the last bit.

Every one of the four operations repeats scipy 1.17's arithmetic (the same numpy and
scipy.linalg calls in the same order), so each result is compared with ``np.array_equal``, not a
tolerance: the filters and plants of the shipped configurations, the simulated robots' transfer
functions, and hypothesis-drawn Butterworth designs (orders 1-8, cutoffs up to just below Nyquist)
and stable plants. Bad arguments raise ValueError naming the argument. And scipy.signal stays
off ``teleop run``'s import path, which is why the module exists.
"""

from __future__ import annotations

import ast
import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy import signal

from drivers.registry import get_backend
from sim_backends import lti
from sim_backends.config import ForceSensorConfig
from sim_backends.phantom import SimPhantom
from sim_backends.quanser import SimQuanserPlanar
from teleop.config import load_config
from teleop.stability import zoh_state_space

CONFIGS = sorted((Path(__file__).resolve().parent.parent / "configs").glob("*.yaml"))
#: the sampling steps the plants are discretized at: the physics and control rates of the
#: configurations, and those the tuner and the stability search try
RATES_HZ = (1000.0, 2000.0, 5000.0, 10000.0, 20000.0)


def scipy_butter(order: int, cutoff_hz: float, sample_rate_hz: float) -> np.ndarray:
    return signal.butter(order, cutoff_hz, fs=sample_rate_hz, output="sos")


def scipy_zoh(a: np.ndarray, b: np.ndarray, c: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    ad, bd, _, _, _ = signal.cont2discrete((a, b, c, np.zeros((1, 1))), dt_s, method="zoh")
    return ad, bd


def assert_same_filter(order: int, cutoff_hz: float, sample_rate_hz: float) -> None:
    expected = scipy_butter(order, cutoff_hz, sample_rate_hz)
    got = lti.butter_lowpass_sos(order, cutoff_hz, sample_rate_hz)
    assert got.shape == expected.shape == ((order + 1) // 2, 6)
    assert np.array_equal(got, expected), (order, cutoff_hz, sample_rate_hz, got - expected)
    assert_same_zi(got)


def assert_same_zi(sos: np.ndarray) -> None:
    """The same rest state, or the same refusal: a cutoff so low that a section's poles round to
    z = 1 has none (``I - A`` singular), and scipy raises numpy's LinAlgError (a ValueError)."""
    try:
        expected = signal.sosfilt_zi(sos)
    except np.linalg.LinAlgError:
        with pytest.raises(np.linalg.LinAlgError):
            lti.sosfilt_zi(sos)
        return
    assert np.array_equal(lti.sosfilt_zi(sos), expected, equal_nan=True)


def assert_same_plant(num: tuple[float, ...], den: tuple[float, ...], dt_s: float) -> None:
    expected = signal.tf2ss(np.asarray(num, float), np.asarray(den, float))
    got = lti.tf2ss(num, den)
    for name, g, e in zip("ABCD", got, expected):
        assert g.shape == e.shape and np.array_equal(g, e), (name, num, den, g, e)
    a, b, c, _ = got
    for name, g, e in zip(("Ad", "Bd"), lti.zoh(a, b, dt_s), scipy_zoh(a, b, c, dt_s)):
        assert g.shape == e.shape and np.array_equal(g, e), (name, num, den, dt_s, g, e)


# -- the shipped configurations ------------------------------------------------------------------
@pytest.fixture(scope="module")
def shipped() -> tuple[set[tuple[int, float, float]], set[tuple[tuple[float, ...], tuple[float, ...]]], set[float]]:
    """From every configs/*.yaml, loaded as ``teleop run`` loads it: each force sensor's (order,
    cutoff, sample rate), each simulated robot axis' transfer function, each physics and control
    rate."""
    filters: set[tuple[int, float, float]] = set()
    plants: set[tuple[tuple[float, ...], tuple[float, ...]]] = set()
    rates: set[float] = set()
    for path in CONFIGS:
        loaded = load_config(path)
        rates.add(loaded.run.controller.rate_hz)
        if loaded.world is not None:
            rates.add(loaded.world.physics_rate_hz)  # type: ignore[attr-defined]
        parsed = [(loaded.run.devices[n].backend, m) for n, m in loaded.devices.items()]
        parsed += [(loaded.run.devices[n].simulated.backend, m) for n, m in loaded.simulated.items()]  # type: ignore[union-attr]
        for backend, model in parsed:
            if isinstance(model, ForceSensorConfig) and model.filter_cutoff_hz is not None:
                filters.add((model.filter_order, model.filter_cutoff_hz, model.sample_rate_hz))
            cls = get_backend(backend).load()
            for axis in getattr(model, "axes", ()):
                transfer_function = getattr(cls, "nominal_transfer_function", lambda *_: None)(model, axis)
                if transfer_function is not None:
                    plants.add(transfer_function)
    return filters, plants, rates


def test_the_shipped_configurations_filters_are_scipys_bit_for_bit(shipped):
    filters, _, _ = shipped
    assert (2, 500.0, 10000.0) in filters  # the JR3 and ATI Gamma of every shipped run
    for order, cutoff_hz, sample_rate_hz in filters:
        assert_same_filter(order, cutoff_hz, sample_rate_hz)


def test_the_shipped_configurations_plants_are_scipys_bit_for_bit(shipped):
    _, plants, rates = shipped
    assert len(plants) == 2  # the PHANToM of eq. (5) and the Quanser
    assert {1000.0, 10000.0} <= rates
    for num, den in plants:
        for rate in sorted(rates | set(RATES_HZ)):
            assert_same_plant(num, den, 1.0 / rate)


@pytest.mark.parametrize("backend", [SimPhantom, SimQuanserPlanar])
def test_the_simulated_robots_default_models_and_the_stability_check_are_scipys(backend):
    model = backend.nominal_transfer_function(backend.Config(), "x")
    assert model is not None
    num, den = model
    for rate in RATES_HZ:
        assert_same_plant(num, den, 1.0 / rate)
        a, b, c, _ = signal.tf2ss(np.asarray(num, float), np.asarray(den, float))
        ad, bd = scipy_zoh(a, b, c, 1.0 / rate)
        got = zoh_state_space(num, den, 1.0 / rate)
        assert all(np.array_equal(g, e) for g, e in zip(got, (ad, bd, c)))


# -- drawn Butterworth designs ---------------------------------------------------------------------
@pytest.mark.parametrize("order", range(1, 9))
@pytest.mark.parametrize("fraction_of_nyquist", [1e-9, 1e-4, 0.01, 0.1, 0.3, 0.5, 0.9, 0.999999, 1.0 - 1e-15])
def test_every_order_odd_and_even_is_scipys_from_near_dc_to_just_below_nyquist(order, fraction_of_nyquist):
    assert_same_filter(order, fraction_of_nyquist * 5000.0, 10000.0)


@settings(max_examples=200, deadline=None)
@given(order=st.integers(1, 8),
       sample_rate_hz=st.floats(1.0, 1e6, allow_nan=False),
       fraction=st.floats(0.0, 1.0, exclude_min=True, exclude_max=True))
def test_drawn_butterworth_designs_are_scipys_bit_for_bit(order, sample_rate_hz, fraction):
    cutoff_hz = fraction * sample_rate_hz / 2
    assume(0.0 < cutoff_hz < sample_rate_hz / 2)
    try:
        expected = scipy_butter(order, cutoff_hz, sample_rate_hz)
    except ValueError:
        # scipy refuses it (a cutoff that normalizes to 0): so must this
        with pytest.raises(ValueError, match="cutoff_hz"):
            lti.butter_lowpass_sos(order, cutoff_hz, sample_rate_hz)
        return
    got = lti.butter_lowpass_sos(order, cutoff_hz, sample_rate_hz)
    assert got.shape == expected.shape == ((order + 1) // 2, 6)
    assert np.array_equal(got, expected, equal_nan=True)
    assert_same_zi(got)


def test_the_filter_starts_at_rest_and_passes_dc():
    """What the sensor relies on: started at ``sosfilt_zi * value``, a constant input comes out
    unchanged (scipy.signal.sosfilt runs the sections; the gain at DC is 1)."""
    for order in range(1, 9):
        sos = lti.butter_lowpass_sos(order, 500.0, 10000.0)
        out, _ = signal.sosfilt(sos, np.full(200, -0.49), zi=lti.sosfilt_zi(sos) * -0.49)
        np.testing.assert_allclose(out, -0.49, rtol=1e-12)


@settings(max_examples=100, deadline=None)
@given(sos=st.lists(st.tuples(*[st.floats(-4.0, 4.0)] * 3, st.floats(0.25, 4.0), *[st.floats(-0.9, 0.9)] * 2),
                    min_size=1, max_size=4))
def test_sosfilt_zi_of_any_sections_is_scipys(sos):
    """Sections that are not Butterworth, with a0 != 1 too (scipy normalizes each first)."""
    assert_same_zi(np.asarray(sos, dtype=float))


# -- drawn plants -----------------------------------------------------------------------------------
@st.composite
def stable_plants(draw):
    """``num/den`` with stable poles (real, or conjugate pairs, decades apart), zeros anywhere, a
    free integrator or two as the robots have, any leading coefficient; ``num`` no longer than ``den``."""
    poles: list[complex] = [0.0] * draw(st.integers(0, 2))
    for _ in range(draw(st.integers(0 if poles else 1, 3))):
        real = -(10.0 ** draw(st.floats(-2.0, 4.0)))
        if draw(st.booleans()):
            imag = 10.0 ** draw(st.floats(-2.0, 4.0))
            poles += [complex(real, imag), complex(real, -imag)]
        else:
            poles.append(real)
    zeros = [draw(st.floats(-1e4, 1e4)) for _ in range(draw(st.integers(0, len(poles))))]
    den = (10.0 ** draw(st.floats(-7.0, 3.0))) * np.real(np.poly(poles))
    num = (10.0 ** draw(st.floats(-3.0, 6.0))) * np.atleast_1d(np.real(np.poly(zeros)))
    return tuple(float(v) for v in num), tuple(float(v) for v in den)


@settings(max_examples=200, deadline=None)
@given(plant=stable_plants(), rate_hz=st.floats(100.0, 1e5))
def test_drawn_stable_plants_are_scipys_bit_for_bit(plant, rate_hz):
    num, den = plant
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", signal.BadCoefficients)  # a drawn zero can cancel a leading term
        warnings.simplefilter("ignore", lti.BadCoefficients)
        assert_same_plant(num, den, 1.0 / rate_hz)


def test_a_leading_numerator_zero_is_trimmed_with_scipys_warning():
    with pytest.warns(signal.BadCoefficients):
        expected = signal.tf2ss([0.0, 1e-15, 2.0, 3.0], [1.0, 2.0, 5.0])
    with pytest.warns(lti.BadCoefficients, match="Badly conditioned"):
        got = lti.tf2ss([0.0, 1e-15, 2.0, 3.0], [1.0, 2.0, 5.0])
    assert all(np.array_equal(g, e) for g, e in zip(got, expected))


def test_a_static_gain_and_leading_denominator_zeros_are_scipys():
    for num, den in (([3.0], [2.0]), ([1.0], [0.0, 0.0, 2.0, 4.0, 0.0]), ([2.0, 1.0], [0.0, 4.0, 1.0])):
        for g, e in zip(lti.tf2ss(num, den), signal.tf2ss(num, den)):
            assert g.shape == e.shape and np.array_equal(g, e)


# -- bad arguments ------------------------------------------------------------------------------------
@pytest.mark.parametrize("cutoff_hz, sample_rate_hz, match", [
    (5000.0, 10000.0, r"cutoff_hz \(5000 Hz\) must be below half of sample_rate_hz \(5000 Hz"),
    (6000.0, 10000.0, "cutoff_hz .* must be below half of sample_rate_hz"),
    (0.0, 10000.0, "cutoff_hz must be > 0"),
    (-10.0, 10000.0, "cutoff_hz must be > 0"),
    (math.nan, 10000.0, "cutoff_hz must be a finite number"),
    (math.inf, 10000.0, "cutoff_hz must be a finite number"),
    (100.0, 0.0, "sample_rate_hz must be a positive finite number"),
    (100.0, -1000.0, "sample_rate_hz must be a positive finite number"),
    (100.0, math.nan, "sample_rate_hz must be a positive finite number"),
])
def test_a_cutoff_at_or_above_nyquist_or_not_positive_is_refused_by_name(cutoff_hz, sample_rate_hz, match):
    with pytest.raises(ValueError, match=match):
        lti.butter_lowpass_sos(2, cutoff_hz, sample_rate_hz)


@pytest.mark.parametrize("order", [0, -1, 2.0, 2.5, True, "2"])
def test_an_order_below_one_or_not_an_integer_is_refused_by_name(order):
    with pytest.raises(ValueError, match="order must be an integer >= 1"):
        lti.butter_lowpass_sos(order, 500.0, 10000.0)  # type: ignore[arg-type]


def test_scipy_refuses_those_filters_too():
    """The refusals are scipy's (its messages differ): at or above Nyquist, at or below 0 Hz."""
    for cutoff_hz in (5000.0, 6000.0, 0.0, -10.0):
        with pytest.raises(ValueError):
            scipy_butter(2, cutoff_hz, 10000.0)


@pytest.mark.parametrize("num, den, match", [
    ([1.0, 2.0, 3.0], [1.0, 2.0], r"improper transfer function: num has degree 2, above den's 1"),
    ([1.0, 0.0], [0.0, 5.0], "improper transfer function: num has degree 1, above den's 0"),
    ([1.0], [0.0, 0.0], "den must have a nonzero coefficient"),
    ([], [1.0, 2.0], "num must be a non-empty 1-D sequence"),
    ([1.0], [[1.0, 2.0]], "den must be a non-empty 1-D sequence"),
    ([1.0], [1.0, math.nan], "den must have finite coefficients"),
    ([math.inf], [1.0, 1.0], "num must have finite coefficients"),
])
def test_an_improper_or_malformed_transfer_function_is_refused_by_name(num, den, match):
    with pytest.raises(ValueError, match=match):
        lti.tf2ss(num, den)


def test_scipy_refuses_the_improper_transfer_functions_too():
    for num, den in (([1.0, 2.0, 3.0], [1.0, 2.0]), ([1.0, 0.0], [0.0, 5.0])):
        with pytest.raises(ValueError, match="Improper transfer function"):
            signal.tf2ss(num, den)


@pytest.mark.parametrize("dt_s", [0.0, -1e-4, math.nan, math.inf])
def test_a_sampling_step_that_is_not_positive_is_refused_by_name(dt_s):
    a, b, _, _ = lti.tf2ss([1.0], [1.0, 1.0, 0.0])
    with pytest.raises(ValueError, match="dt_s must be a positive finite number"):
        lti.zoh(a, b, dt_s)


def test_mismatched_state_matrices_are_refused_by_name():
    with pytest.raises(ValueError, match="a must be a square matrix"):
        lti.zoh(np.zeros((2, 3)), np.zeros((2, 1)), 1e-3)
    with pytest.raises(ValueError, match="b must be a matrix with a's 2 rows"):
        lti.zoh(np.zeros((2, 2)), np.zeros((3, 1)), 1e-3)


@pytest.mark.parametrize("sos, match", [
    (np.zeros((2, 5)), r"sos must have shape \(n_sections, 6\)"),
    (np.zeros((0, 6)), r"sos must have shape \(n_sections, 6\)"),
    (np.zeros(6), r"sos must have shape \(n_sections, 6\)"),
    (np.array([[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]]), "sos section 0: its denominator"),
])
def test_malformed_sections_are_refused_by_name(sos, match):
    with pytest.raises(ValueError, match=match):
        lti.sosfilt_zi(sos)


# -- the point of it ---------------------------------------------------------------------------------------
def scipy_parts_imported(modules: str) -> list[str]:
    """Which of scipy.signal and scipy.stats a fresh interpreter has loaded after importing ``modules``."""
    probe = (f"import sys, {modules}; "
             "print(sorted({m.split('.')[1] for m in sys.modules if m.startswith(('scipy.signal', 'scipy.stats'))}))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True)
    return ast.literal_eval(done.stdout)  # the list of str the probe printed


def test_teleop_runs_imports_leave_scipy_signal_out():
    """The modules ``teleop run`` imports (the CLI, the service, the world, the sensors, the
    robots, the stability check, the metrics) load neither scipy.signal (0.7-0.85 s) nor
    scipy.stats, which it pulls in; the probe does see scipy.signal when it is imported."""
    run = ("teleop.cli, teleop.service, teleop.stability, teleop.analysis, sim_backends.world, "
           "sim_backends.force_sensor, sim_backends.phantom, sim_backends.quanser")
    assert scipy_parts_imported(run) == []
    assert "signal" in scipy_parts_imported(run + ", scipy.signal")
