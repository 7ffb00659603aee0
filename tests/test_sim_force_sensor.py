"""The simulated JR3 / ATI Gamma signal chain, stage by stage, against what each stage should do.

truth F_ext + m (g - a) -> on-board Butterworth -> + bias + noise -> saturation -> quantization,
sampled every 1 / sample_rate_hz on the world's physics steps and held between.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal, stats

from drivers import DeviceStateError, RobotCommand, create_device

PHYSICS_HZ = 10000.0
GRAVITY = (0.0, 0.0, -9.81)
GRAVITY6 = GRAVITY + (0.0, 0.0, 0.0)  # per wrench channel: no torque from a point load at the origin
TINY = (1e-9,) * 6  # a resolution fine enough that quantization does not hide other effects
SILENT = {"noise_variance_n2": 0.0, "torque_noise_variance_nm2": 0.0}


def rig(sim_rig, backend="sim.jr3", robot_axes=("x",), world=None, **sensor):
    """A world at 10 kHz, a PHANToM 'slave' with ``robot_axes`` and sensor 'ft' mounted on it."""
    world_config = {"physics_rate_hz": PHYSICS_HZ, "gravity_m_s2": GRAVITY, **(world or {})}
    sensor = {"mounted_on": "slave", "sample_rate_hz": PHYSICS_HZ, **sensor}
    w, devices = sim_rig(
        world_config, [("sim.phantom", "slave", {"axes": list(robot_axes)}), (backend, "ft", sensor)]
    )
    return w, devices["slave"], devices["ft"]


def collect(world, sensor, steps, before_step=None):
    """Step the world ``steps`` times; return the (steps, 6) array of readings after each step."""
    out = np.empty((steps, 6))
    dt = world.physics_dt_s
    for k in range(steps):
        if before_step is not None:
            before_step(k)
        world.step(dt)
        out[k] = sensor.read_wrench().axes()
    return out


def chi2_bounds(n: int, alpha: float = 1e-6) -> tuple[float, float]:
    """Two-sided bounds on sample variance / true variance for n normal samples."""
    return stats.chi2.ppf(alpha / 2, n - 1) / (n - 1), stats.chi2.ppf(1 - alpha / 2, n - 1) / (n - 1)


# -- noise -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "backend, force_var, torque_var",
    [("sim.jr3", 0.005, 1e-6), ("sim.ati_gamma", 0.02, 4e-6)],
)
def test_output_noise_has_the_configured_variance(sim_rig, backend, force_var, torque_var):
    _, _, ft = rig(sim_rig, backend, noise_variance_n2=force_var, torque_noise_variance_nm2=torque_var)
    n = 20000
    readings = collect(ft.world, ft, n)
    res = np.asarray(ft.resolution)
    # quantizing a signal with sigma >> one count adds res^2 / 12 (Sheppard)
    expected = np.array([force_var] * 3 + [torque_var] * 3) + res**2 / 12
    low, high = chi2_bounds(n)
    ratio = readings.var(axis=0, ddof=1) / expected
    assert np.all(ratio > low) and np.all(ratio < high), ratio
    # white at the sample rate: lag-1 autocorrelation within ~5 standard errors of zero
    centred = readings - readings.mean(axis=0)
    lag1 = (centred[1:] * centred[:-1]).mean(axis=0) / centred.var(axis=0)
    assert np.all(np.abs(lag1) < 5 / math.sqrt(n)), lag1


def test_noise_variance_defaults_to_the_worlds(sim_rig):
    world_noise = {"noise": {"variance_n2": 0.01, "torque_variance_nm2": 2e-6}}
    _, _, ft = rig(sim_rig, world=world_noise)
    n = 20000
    readings = collect(ft.world, ft, n)
    expected = np.array([0.01] * 3 + [2e-6] * 3) + np.asarray(ft.resolution) ** 2 / 12
    low, high = chi2_bounds(n)
    ratio = readings.var(axis=0, ddof=1) / expected
    assert np.all(ratio > low) and np.all(ratio < high), ratio


# -- bias, tool weight, tare -------------------------------------------------------------------
BIAS = (0.31, -0.27, 0.52, 0.011, -0.023, 0.0047)


@pytest.mark.parametrize("backend", ["sim.jr3", "sim.ati_gamma"])
def test_mean_is_bias_plus_tool_weight_and_tare_removes_it(sim_rig, backend):
    mass = 0.05
    _, _, ft = rig(sim_rig, backend, tool_mass_kg=mass, bias=BIAS, noise_variance_n2=0.005, torque_noise_variance_nm2=1e-6)
    sigma = np.sqrt([0.005] * 3 + [1e-6] * 3)
    expected = np.asarray(BIAS) + mass * np.asarray(GRAVITY6)

    n = 5000
    before = collect(ft.world, ft, n)
    np.testing.assert_array_less(np.abs(before.mean(axis=0) - expected), 5 * sigma / math.sqrt(n))

    tare_samples = 1000
    removed = ft.tare(samples=tare_samples)
    np.testing.assert_array_less(np.abs(np.asarray(removed.axes()) - expected), 5 * sigma / math.sqrt(tare_samples))

    after = collect(ft.world, ft, n)
    bound = 5 * sigma / math.sqrt(tare_samples) + 5 * sigma / math.sqrt(n)
    np.testing.assert_array_less(np.abs(after.mean(axis=0)), bound)
    # tare shifts the output; it does not touch the noise
    low, high = chi2_bounds(n)
    ratio = after.var(axis=0, ddof=1) / (sigma**2 + np.asarray(ft.resolution) ** 2 / 12)
    assert np.all(ratio > low) and np.all(ratio < high)


def test_tare_state_and_argument_checks(sim_rig):
    world, devices = sim_rig({}, [("sim.phantom", "slave", {"axes": ["x"]})])
    ft = create_device("sim.jr3", "ft", {"mounted_on": "slave"}, {"world": world})
    with pytest.raises(DeviceStateError, match=r"ft: tare\(\) needs state INACTIVE or ACTIVE, but the device is UNCONFIGURED"):
        ft.tare()
    ft.configure()
    ft.tare(samples=10)  # allowed while INACTIVE
    with pytest.raises(ValueError, match="samples >= 1"):
        ft.tare(samples=0)
    with pytest.raises(DeviceStateError, match=r"read_wrench\(\) needs state ACTIVE, but the device is INACTIVE"):
        ft.read_wrench()
    ft.shutdown()


# -- quantization ------------------------------------------------------------------------------
def assert_whole_counts(values: np.ndarray, resolution) -> None:
    counts = values / np.asarray(resolution)
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)


@pytest.mark.parametrize("backend", ["sim.jr3", "sim.ati_gamma"])
def test_every_output_is_a_whole_number_of_counts(sim_rig, backend):
    mass = 0.02
    _, _, ft = rig(sim_rig, backend, tool_mass_kg=mass, filter_cutoff_hz=None, bias=BIAS, **SILENT)
    body = ft.world.bodies["slave"]
    force = lambda k: 7.3 * math.sin(0.013 * k) + 0.002 * k  # noqa: E731

    def push(k):
        body.external_force_n[0] = force(k)

    readings = collect(ft.world, ft, 600, push)
    assert_whole_counts(readings, ft.resolution)
    # and the nearest count to the true value: within half a count of truth + bias
    truth = np.tile(np.asarray(BIAS) + mass * np.asarray(GRAVITY6), (600, 1))
    truth[:, 0] += [force(k) for k in range(600)]
    assert np.all(np.abs(readings - truth) <= np.asarray(ft.resolution) / 2 * (1 + 1e-9))
    assert len(np.unique(readings[:, 0])) > 100  # the x channel really moved through many counts


def test_noisy_outputs_are_whole_counts_too(sim_rig):
    _, _, ft = rig(sim_rig, "sim.ati_gamma", bias=BIAS)
    assert_whole_counts(collect(ft.world, ft, 2000), ft.resolution)


# -- saturation --------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["sim.jr3", "sim.ati_gamma"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_large_force_saturates_at_rated_range_and_is_counted(sim_rig, backend, sign):
    _, _, ft = rig(sim_rig, backend, filter_cutoff_hz=None)
    limit = ft.rated_range[0]
    ft.world.bodies["slave"].external_force_n[0] = sign * 1000.0
    before = ft.health().counters.get("saturated", 0)
    readings = collect(ft.world, ft, 50)
    assert np.all(readings[:, 0] == sign * limit)
    assert ft.health().counters["saturated"] - before == 50  # one per sample, one sample per step
    assert np.all(np.abs(readings[:, 1:]) < np.asarray(ft.rated_range[1:]))  # the other axes are not clipped


def test_filtered_large_force_ends_saturated(sim_rig):
    _, _, ft = rig(sim_rig)  # default on-board filter
    ft.world.bodies["slave"].external_force_n[0] = 1000.0
    readings = collect(ft.world, ft, 200)
    assert readings[-1, 0] == ft.rated_range[0]
    assert np.all(readings[:, 0] <= ft.rated_range[0])
    assert ft.health().counters["saturated"] >= 150


@pytest.mark.parametrize("backend", ["sim.jr3", "sim.ati_gamma"])
def test_saturation_on_an_axis_the_robot_does_not_move_along(sim_rig, backend):
    """A bias beyond the range on y (the robot moves along x only) clips at the range and counts."""
    _, _, ft = rig(sim_rig, backend, bias=(0.0, -500.0, 0.0, 0.0, 0.0, 0.0))
    before = ft.health().counters.get("saturated", 0)
    readings = collect(ft.world, ft, 40)
    assert np.all(readings[:, 1] == -ft.rated_range[1])
    assert ft.health().counters["saturated"] - before == 40


@pytest.mark.parametrize(
    "bias_x, external_x, clipped",
    [(500.0, 0.0, True), (-500.0, 0.0, True), (200.0, -150.0, False), (50.0, 100.0, True)],
)
def test_saturation_on_a_driven_axis_is_counted_once_per_clipped_sample(sim_rig, bias_x, external_x, clipped):
    """x is driven (the robot moves along it): count a sample iff its x value is clipped, and count it once."""
    _, _, ft = rig(sim_rig, filter_cutoff_hz=None, bias=(bias_x, 0.0, 0.0, 0.0, 0.0, 0.0))
    limit = ft.rated_range[0]
    ft.world.bodies["slave"].external_force_n[0] = external_x
    before = ft.health().counters.get("saturated", 0)
    readings = collect(ft.world, ft, 30)
    raw = bias_x + external_x
    np.testing.assert_allclose(readings[:, 0], max(-limit, min(limit, raw)), atol=0.5)
    assert (abs(raw) > limit) is clipped
    assert ft.health().counters.get("saturated", 0) - before == (30 if clipped else 0)


# -- tool inertia ------------------------------------------------------------------------------
# Eq. (5), x/u = (s^2 + 5.716 s + 9.201e4) / (s^2 (3.329e-6 s^2 + 0.001226 s + 1.536)).
EQ5_N = (9.201e4, 5.716, 1.0)  # ascending powers of s
EQ5_Q = (1.536, 0.001226, 3.329e-6)
G0 = EQ5_N[0] / EQ5_Q[0]


def eq5_step_velocity(t: np.ndarray, u: float) -> np.ndarray:
    """Velocity after a step of effort ``u`` at t = 0 from rest: partial fractions of u N / (s^2 Q)."""
    (n0, n1, n2), (a0, a1, a2) = EQ5_N, EQ5_Q
    q0 = n0 / a0
    q1 = (n1 - a1 * q0) / a0
    p = np.roots([a2, a1, a0])[0]
    r = (n2 * p * p + n1 * p + n0) / (p**2 * (2 * a2 * p + a1))
    return u * (q0 * t + q1 + 2 * np.real(r * np.exp(p * t)))


def test_accelerating_tool_reads_minus_m_a_out_of_contact(sim_rig):
    mass = 0.2
    _, slave, ft = rig(sim_rig, tool_mass_kg=mass, filter_cutoff_hz=None, resolution=TINY, **SILENT)
    world, plant = ft.world, ft.world.bodies["slave"].plants[0]
    u, dt = 1e-4, ft.world.physics_dt_s
    fx, fz, a_plant, t = [], [], [], []
    for _ in range(3000):
        slave.write_command(RobotCommand(world.time_s, (u,)))
        world.step(dt)
        w = ft.read_wrench()
        fx.append(w.fx_n)
        fz.append(w.fz_n)
        a_plant.append(plant.acceleration_m_s2)
        t.append(world.time_s)
    t = np.asarray(t)
    fx = np.asarray(fx)
    a_exact = (eq5_step_velocity(t, u) - eq5_step_velocity(t - dt, u)) / dt  # mean over each step
    tol = 1e-9 / 2 + 1e-9 * np.abs(fx)
    assert np.all(np.abs(fx - (-mass * np.asarray(a_plant))) <= tol)
    assert np.all(np.abs(fx - (-mass * a_exact)) <= tol + 1e-7)
    # after the transient the acceleration is eq. (5)'s low-frequency gain times the effort
    np.testing.assert_allclose(fx[t > 0.2], -mass * G0 * u, rtol=1e-6)
    # the weight stays on z, untouched by the motion along x
    np.testing.assert_allclose(fz, mass * GRAVITY[2], atol=1e-9)


def test_filter_starts_at_steady_state_for_the_tool_weight(sim_rig):
    """A robot moving along z: the weight goes through the filter, which must start settled (no transient from 0)."""
    mass = 0.1
    _, _, ft = rig(sim_rig, robot_axes=("x", "y", "z"), tool_mass_kg=mass, resolution=TINY, **SILENT)
    readings = np.vstack([ft.read_wrench().axes(), collect(ft.world, ft, 100)])
    np.testing.assert_allclose(readings[:, 2], mass * GRAVITY[2], atol=1e-9)


# -- on-board filter ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "order, cutoff_hz, gravity_x",
    [(2, 500.0, 0.0), (4, 200.0, -3.0), (1, 1000.0, 0.0)],
)
def test_filter_output_follows_sosfilt_of_the_same_butterworth(sim_rig, order, cutoff_hz, gravity_x):
    mass = 0.05
    _, _, ft = rig(
        sim_rig,
        world={"gravity_m_s2": (gravity_x, 0.0, -9.81)},
        tool_mass_kg=mass,
        filter_order=order,
        filter_cutoff_hz=cutoff_hz,
        resolution=TINY,
        **SILENT,
    )
    body = ft.world.bodies["slave"]
    steps = 400
    external = np.zeros(steps)
    external[20:200] = 5.0
    external[200:] = -2.5

    def push(k):
        body.external_force_n[0] = external[k]

    readings = collect(ft.world, ft, steps, push)
    truth = external + mass * gravity_x
    sos = signal.butter(order, cutoff_hz, fs=PHYSICS_HZ, output="sos")
    expected = signal.sosfilt(sos, truth, zi=signal.sosfilt_zi(sos) * (mass * gravity_x))[0]
    np.testing.assert_allclose(readings[:, 0], expected, rtol=0, atol=1e-9)
    # the filter really filters: the first sample after the step is well below the step
    assert abs(readings[20, 0] - mass * gravity_x) < 0.5 * 5.0


# -- sample rate -------------------------------------------------------------------------------
def test_half_rate_sensor_holds_each_sample_for_two_physics_steps(sim_rig):
    """The configure-time sample is the t = 0 sample; the next ones are due at 2h, 4h, ... (h = physics step)."""
    _, _, ft = rig(sim_rig, sample_rate_hz=PHYSICS_HZ / 2, filter_cutoff_hz=None, resolution=TINY, **SILENT)
    body, h = ft.world.bodies["slave"], ft.world.physics_dt_s
    ramp = lambda k: 0.01 * k  # noqa: E731  external force during physics step k (1-based)
    assert ft.read_wrench().timestamp_s == 0.0
    for k in range(1, 41):
        body.external_force_n[0] = ramp(k)
        ft.world.step(h)
        w = ft.read_wrench()
        last_sample_step = 2 * (k // 2)
        assert w.timestamp_s == pytest.approx(last_sample_step * h, abs=1e-12), f"after physics step {k}"
        assert w.fx_n == pytest.approx(ramp(last_sample_step), abs=1e-8), f"after physics step {k}"


def test_half_rate_sensor_stays_on_its_sample_grid_over_a_long_run(sim_rig):
    """Over 5 s at 10 kHz, a new sample comes exactly every second physics step (no drift of the schedule)."""
    _, _, ft = rig(sim_rig, sample_rate_hz=PHYSICS_HZ / 2)
    world, h = ft.world, ft.world.physics_dt_s
    changes = []
    last = ft.read_wrench().timestamp_s
    for k in range(1, 50001):
        world.step(h)
        stamp = ft.read_wrench().timestamp_s
        if stamp != last:
            changes.append(k)
            last = stamp
    gaps = np.diff(changes[5:])
    bad = [(changes[5 + i + 1], int(g)) for i, g in enumerate(gaps) if g != 2]
    assert not bad, f"(physics step, steps since the previous sample) off the 2-step grid: {bad}"
    assert len(changes) in (25000, 25001)


@settings(max_examples=60, deadline=None)
@given(order=st.integers(1, 8), ratio=st.floats(1e-6, 0.499), sample_rate_hz=st.floats(100.0, 1e5))
def test_every_cutoff_the_config_accepts_gives_a_filter_with_a_finite_rest_state(order, ratio, sample_rate_hz):
    """What ForceSensorConfig admits, the sensor can build: no singular filter at construction."""
    from sim_backends.config import JR3Config
    from sim_backends.lti import butter_lowpass_sos, sosfilt_zi

    cutoff_hz = ratio * sample_rate_hz
    config = JR3Config(mounted_on="master_robot", sample_rate_hz=sample_rate_hz, filter_cutoff_hz=cutoff_hz,
                       filter_order=order)
    zi = sosfilt_zi(butter_lowpass_sos(config.filter_order, cutoff_hz, sample_rate_hz))
    assert np.all(np.isfinite(zi))


def test_a_cutoff_too_low_to_compute_is_refused_by_rule():
    from pydantic import ValidationError

    from sim_backends.config import JR3Config

    with pytest.raises(ValidationError, match="must be at least 1e-06 of sample_rate_hz"):
        JR3Config(mounted_on="master_robot", sample_rate_hz=10000.0, filter_cutoff_hz=1e-6)
