"""teleop tune (teleop/tune.py, `teleop tune`): gains for a control rate on the PHANToM (sim_mva) and
the Quanser (exp_mva) models, their margins, the contact loop, the written configuration, and the
refusals. A full run of each model at each rate checks the paper's bands."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_backends.phantom import EQ5_DENOMINATOR, EQ5_NUMERATOR
from sim_backends.quanser import QuanserConfig, SimQuanserPlanar
from teleop import tune
from teleop.cli import _rate_hz, main
from teleop.config import load_config
from teleop.stability import contact_loop_roots, pid_pole_radius

ROOT = Path(__file__).resolve().parent.parent
PHANTOM = (EQ5_NUMERATOR, EQ5_DENOMINATOR)
QUANSER = SimQuanserPlanar.nominal_transfer_function(QuanserConfig(axes=["x"]), "x")
MODELS = {"phantom": ROOT / "configs" / "sim_mva.yaml", "quanser": ROOT / "configs" / "exp_mva.yaml"}
RATES_HZ = (1000.0, 2000.0, 5000.0)
#: the paper's acceptance bands (the issue's): HFCS ratio, force MAE, firm contact, safety
HFCS_RATIO_BAND = (0.85, 1.10)
FORCE_MAE_MAX_N = 0.20
FIRM_CONTACT_MIN_S = 15.0


#: exp_mva's devices are on a CAN bus that 5 kHz overloads: its Quanser is tuned as simulated
SIMULATE = {"phantom": False, "quanser": True}


@pytest.fixture(scope="module")
def tuned(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, float], tuple[tune.Tuning, Path]]:
    """Every model at every rate, tuned and written as `teleop tune --write` writes it, once for
    the module (the CLI's own writing is tested below)."""
    out = tmp_path_factory.mktemp("tuned")
    results = {}
    for model, config in MODELS.items():
        loaded = load_config(config, simulate=SIMULATE[model])
        for rate in RATES_HZ:
            target = out / f"{model}_{rate:g}.yaml"
            tuning = tune.tune(loaded, rate)
            target.write_text(tune.tuned_yaml(tuning, config, target, "test"))
            results[(model, rate)] = (tuning, target)
    return results


def _run(config: Path, out: Path, *overrides: str) -> tuple[int, dict]:
    code = main(["run", str(config), "--backend", "sim", "--out", str(out), "--no-progress", "--no-plots",
                 *[arg for value in overrides for arg in ("--set", value)]])
    return code, json.loads((out / "metrics.json").read_text())


# --------------------------------------------------------------------------------------------
# The loop analysis
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("plant", [PHANTOM, QUANSER], ids=["phantom", "quanser"])
@pytest.mark.parametrize("rate", [1000.0, 3000.0, 10000.0])
@pytest.mark.parametrize("gains", [(0.37, 9.0, 0.0046), (125.0, 9.21, 0.0103), (1000.0, 0.0, 20.0)])
def test_the_pole_radius_is_that_of_the_stability_check(plant, rate, gains) -> None:
    """The tuner's radius (the plant sampled once) is validate's (teleop.stability.pid_pole_radius)."""
    assert tune._DiscreteLoop(plant, rate).pole_radius(*gains) == pytest.approx(
        pid_pole_radius(plant[0], plant[1], *gains, rate), rel=1e-9)


@pytest.mark.parametrize("plant, gains, rate", [(PHANTOM, (0.37, 9.0, 0.0046), 1000.0),
                                                (QUANSER, (1000.0, 0.0, 20.0), 1000.0)], ids=["phantom", "quanser"])
def test_the_gain_margin_is_how_far_the_gains_scale_before_the_loop_goes_unstable(plant, gains, rate) -> None:
    """Scaled by the gain margin less 0.3 dB either way the loop stays stable; by the margin plus
    0.3 dB, one way or the other, it is unstable: the margin is the stability boundary's distance."""
    quality = tune._DiscreteLoop(plant, rate).quality(*gains)
    assert math.isfinite(quality.gain_margin_db) and quality.pole_radius < 1.0

    def radius(db: float) -> float:
        f = 10.0 ** (db / 20.0)
        return pid_pole_radius(plant[0], plant[1], gains[0] * f, gains[1] * f, gains[2] * f, rate)

    inside, outside = quality.gain_margin_db - 0.3, quality.gain_margin_db + 0.3
    assert radius(inside) < 1.0 and radius(-inside) < 1.0
    assert max(radius(outside), radius(-outside)) >= 1.0


def test_the_hand_found_1khz_gains_have_the_margins_the_readme_gives() -> None:
    """configs/vcan_mva.yaml's gains at 1 kHz: radius 0.95 (README), 3.8 dB and 26 deg, 191 rad/s."""
    q = tune._DiscreteLoop(PHANTOM, 1000.0).quality(0.37, 9.0, 0.0046)
    assert q.pole_radius == pytest.approx(0.95, abs=5e-4)
    assert q.gain_margin_db == pytest.approx(3.8, abs=0.1) and q.phase_margin_deg == pytest.approx(25.8, abs=0.3)
    assert q.bandwidth_rad_s == pytest.approx(191.0, rel=0.01)


@settings(max_examples=12, deadline=None)
@given(mass_kg=st.floats(0.05, 3.0), friction=st.floats(0.0, 20.0), rate=st.sampled_from([500.0, 1000.0, 4000.0]))
def test_every_gain_the_search_offers_meets_the_margins_by_an_independent_check(mass_kg, friction, rate) -> None:
    """Whatever the plant (a Quanser-like mass with friction), what feasible_gains returns is
    stable with the stated radius by validate's own check, and meets the gain and phase margins."""
    plant = SimQuanserPlanar.nominal_transfer_function(
        QuanserConfig(axes=["x"], equivalent_mass_kg=mass_kg, viscous_friction_ns_per_m=friction), "x")
    gains = tune.feasible_gains(plant, rate, integral=False)
    assert gains, "a PD always serves a mass at these rates"
    bandwidths = [g.bandwidth_rad_s for g in gains]
    assert bandwidths == sorted(bandwidths, reverse=True)
    for g in gains[:5]:
        assert pid_pole_radius(plant[0], plant[1], g.kp, g.ki, g.kd, rate) <= tune.MARGINS.pole_radius_max(rate) + 1e-12
        assert g.gain_margin_db >= tune.MARGINS.gain_margin_db and g.phase_margin_deg >= tune.MARGINS.phase_margin_deg


def test_the_contact_loop_agrees_with_contact_loop_roots_at_a_high_rate() -> None:
    """Sampled fast enough, the discrete contact loop's least damped root is the continuous one's
    (the README's exp_mva numbers: -30.1 +- 116.8j 1/s with the 20 g layer, no sensor filter)."""
    from sim_backends.tissue import TissueConfig
    from teleop.impedance import Impedance

    tissue = TissueConfig(touched_by="s", stiffness_n_per_m=400, mass_kg=0.02, contact_stiffness_n_per_m=4000,
                          contact_damping_ns_per_m=20.0).force_per_displacement()
    model = Impedance(0.02, 1.4, 50.0)
    loop = tune._ContactPlant(QUANSER, tissue, ((1.0,), (1.0,)), 100_000.0).loop(1000.0, 0.0, 20.0, model, with_continuous=True)
    roots = contact_loop_roots(QUANSER, 1000.0, 0.0, 20.0, (0.02, 1.4, 50.0), tissue)
    least = roots[(roots.real / abs(roots)).argmax()]
    assert loop.continuous_root == pytest.approx(complex(least))
    assert loop.least_damped_root.real == pytest.approx(-30.1, abs=1.0)
    assert abs(loop.least_damped_root.imag) == pytest.approx(116.8, abs=1.5)


# --------------------------------------------------------------------------------------------
# Tuned configurations
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("model", list(MODELS))
@pytest.mark.parametrize("rate", RATES_HZ)
def test_the_tuned_configuration_validates_and_meets_every_margin(tuned, model, rate) -> None:
    tuning, path = tuned[(model, rate)]
    loaded = load_config(path, simulate=SIMULATE[model])  # validate's checks: the rate, both loops' stability
    assert loaded.run.controller.rate_hz == rate
    raw = yaml.safe_load(path.read_text())
    assert (path.parent / raw["extends"]).resolve() == MODELS[model].resolve()
    for role in tuning.roles:
        pid = getattr(loaded.run.controller, role.role).pid
        assert (pid.kp, pid.ki, pid.kd) == (role.chosen.kp, role.chosen.ki, role.chosen.kd)
        assert role.chosen.meets(tune.MARGINS, rate)
        plant = tune.robot_model(loaded, role.device, "x")[0]
        assert pid_pole_radius(plant[0], plant[1], pid.kp, pid.ki, pid.kd, rate) <= tune.MARGINS.pole_radius_max(rate)
    slave = tuning.roles[1]
    assert slave.contact is not None and slave.contact.damping_ratio >= tune.MARGINS.contact_damping_ratio
    assert slave.contact.model == loaded.run.controller.slave.contact.impedance()


@pytest.mark.parametrize("rate", RATES_HZ)
def test_the_paper_contact_model_is_too_light_for_the_phantom_and_a_heavier_one_is_proposed(tuned, rate) -> None:
    """The 4 g Z_s2 on the PHANToM: no gains damp the contact loop at these rates; the proposal is
    heavier, the lightest (1% lighter is served by no candidate), and lighter at a higher rate."""
    tuning, _ = tuned[("phantom", rate)]
    slave = tuning.roles[1]
    assert slave.proposed_model is not None and slave.proposed_model.mass_kg > 0.004
    assert slave.configured_contact is not None and slave.configured_contact.damping_ratio < 0.0
    loaded = load_config(MODELS["phantom"])
    plant = tune.robot_model(loaded, "slave_robot", "x")[0]
    contact = tune._ContactPlant(plant, loaded.world.tissue.force_per_displacement(),
                                 tune._sensor_filter(loaded, "slave_sensor"), rate)
    lighter = tune._with_mass(loaded.run.controller.slave.contact, 0.98 * slave.proposed_model.mass_kg)
    gains = tune.feasible_gains(plant, rate, integral=True)
    assert tune._first_stable(contact, gains, lighter, tune.MARGINS) is None
    assert "proposed contact model" in tuning.report()


def test_the_proposed_mass_falls_with_the_rate(tuned) -> None:
    masses = [tuned[("phantom", rate)][0].roles[1].proposed_model.mass_kg for rate in RATES_HZ]
    assert masses[0] > masses[1] > masses[2]


def test_the_1khz_phantom_gains_are_of_the_quality_of_the_hand_found_ones(tuned) -> None:
    """configs/vcan_mva.yaml's gains (found by hand) vs the tuned master's at 1 kHz: the tuned
    ones meet the margins the hand-found miss, within 15% of their bandwidth and gains."""
    chosen = tuned[("phantom", 1000.0)][0].roles[0].chosen
    hand = tune._DiscreteLoop(PHANTOM, 1000.0).quality(0.37, 9.0, 0.0046)
    assert chosen.gain_margin_db > hand.gain_margin_db and chosen.phase_margin_deg > hand.phase_margin_deg
    assert chosen.bandwidth_rad_s == pytest.approx(hand.bandwidth_rad_s, rel=0.15)
    assert chosen.kp == pytest.approx(0.37, rel=0.15) and chosen.ki == pytest.approx(9.0, rel=0.15)
    assert chosen.kd == pytest.approx(0.0046, rel=0.3)


@pytest.mark.parametrize("model", list(MODELS))
@pytest.mark.parametrize("rate", RATES_HZ)
def test_a_full_run_of_the_tuned_configuration_meets_the_paper_bands(tuned, tmp_path, model, rate) -> None:
    """sim_mva's whole 40 s; exp_mva's first 25 s (its first 2 N and 3.5 N holds: 19 s of firm
    contact, of its 55 s), to keep the suite's time. The contact loop holds: firm contact within a
    few touches (exp_mva touches a few times first, as with the gains found by hand), no fault."""
    _, path = tuned[(model, rate)]
    code, metrics = _run(path, tmp_path / "run", *(["duration_s=25"] if model == "quanser" else []))
    assert code == 0 and metrics["safety_state"] == "ok" and metrics["faults"] == []
    assert HFCS_RATIO_BAND[0] <= metrics["hfcs_ratio"] <= HFCS_RATIO_BAND[1]
    assert metrics["force_mae_n"] <= FORCE_MAE_MAX_N
    assert metrics["firm_contact_s"] >= FIRM_CONTACT_MIN_S
    assert metrics["contact_episodes"] <= 5


# --------------------------------------------------------------------------------------------
# The command's refusals
# --------------------------------------------------------------------------------------------


def test_an_existing_file_is_never_overwritten_without_force(tmp_path, capsys) -> None:
    target = tmp_path / "tuned.yaml"
    target.write_text("precious: true\n")
    assert main(["tune", str(MODELS["phantom"]), "--rate", "2000", "--write", str(target)]) == 2
    assert target.read_text() == "precious: true\n"
    err = capsys.readouterr().err
    assert "--write" in err and "already exists" in err and "--force" in err
    assert main(["tune", str(MODELS["phantom"]), "--rate", "2000", "--write", str(target), "--force"]) == 0
    assert load_config(target).run.controller.rate_hz == 2000.0


@pytest.mark.parametrize("rate", ["0", "-1000", "abc", "nan", "inf", "1e9", ""])
def test_a_bad_rate_is_refused_naming_the_option_and_the_rule(capsys, rate) -> None:
    assert main(["tune", str(MODELS["phantom"]), "--rate", rate]) == 2
    err = capsys.readouterr().err
    assert "--rate" in err and ("not a number" in err or "outside" in err) and "Traceback" not in err


@given(text=st.text(max_size=12))
@settings(max_examples=100, deadline=None)
def test_the_rate_option_takes_any_text_without_crashing(text) -> None:
    """Any text is a rate within the loop's range or argparse's error, never another exception."""
    try:
        value = _rate_hz(text)
    except argparse.ArgumentTypeError as exc:
        assert "Hz" in str(exc) or "number" in str(exc)
    else:
        assert 10.0 <= value <= 100_000.0


@pytest.mark.parametrize("case", ["missing config", "missing directory", "not yaml", "the config itself"])
def test_bad_files_are_refused_with_one_message(tmp_path, capsys, case) -> None:
    config, write = str(MODELS["phantom"]), str(tmp_path / "new.yaml")
    if case == "missing config":
        config = str(tmp_path / "nowhere.yaml")
    elif case == "missing directory":
        write = str(tmp_path / "no" / "such" / "dir" / "new.yaml")
    elif case == "not yaml":
        write = str(tmp_path / "new.txt")
    else:
        write = config
    before = MODELS["phantom"].read_text()
    assert main(["tune", config, "--rate", "1000", "--write", write]) == 2
    err = capsys.readouterr().err.strip()
    assert err and "Traceback" not in err
    assert (config if case == "missing config" else "--write") in err
    assert MODELS["phantom"].read_text() == before
    assert not (tmp_path / "new.yaml").exists()


def test_a_rate_no_gains_serve_is_refused_with_the_reason(capsys) -> None:
    """At 20 Hz the PHANToM's double integrator cannot be held with these margins: exit 2, why."""
    assert main(["tune", str(MODELS["phantom"]), "--rate", "20"]) == 2
    err = capsys.readouterr().err
    assert "20 Hz" in err and "meet the margins" in err and "gain margin" in err


def test_a_tuned_configuration_that_does_not_validate_is_not_written(tmp_path, capsys) -> None:
    """exp_mva at 5 kHz: gains exist, but its CAN bus cannot carry 5 kHz: exit 2 with validate's
    reason, nothing written; as simulated devices (--backend sim) it is written."""
    target = tmp_path / "exp_5k.yaml"
    assert main(["tune", str(MODELS["quanser"]), "--rate", "5000", "--write", str(target)]) == 2
    err = capsys.readouterr().err
    assert "does not validate" in err and "overloaded" in err and not target.exists()
    assert main(["tune", str(MODELS["quanser"]), "--rate", "5000", "--backend", "sim", "--write", str(target)]) == 0
    assert load_config(target, simulate=True).run.controller.rate_hz == 5000.0
    assert "--backend sim" in capsys.readouterr().out
