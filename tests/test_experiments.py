"""The paper's experiments (Sec. 5.1, Table 5) in simulation: configs/exp_mva.yaml and exp_stc.yaml.

Table 5 is replicated in kind: the same quantities, near the paper's values, with the
differences explained in the README. The bounds below are the paper's values with the margins the
README argues for, not this run's numbers.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from teleop.cli import main


def _run(tmp_path: Path, config: str, *extra: str) -> dict:
    out = tmp_path / Path(config).stem
    code = main(["run", config, "--out", str(out), "--no-progress", "--no-plots", *extra])
    metrics = json.loads((out / "metrics.json").read_text())
    assert code == 0, metrics.get("faults")
    return metrics


@pytest.mark.parametrize("config, backend", [("configs/exp_mva.yaml", ()), ("configs/exp_stc.yaml", ("--backend", "sim"))])
def test_table_5_in_kind(tmp_path: Path, config: str, backend: tuple[str, ...]) -> None:
    """Scenario 1 over the virtual CAN bus as configured, scenario 2 in-process (the same devices)."""
    m = _run(tmp_path, config, *backend)
    assert m["safety_state"] == "ok"
    assert m["firm_contact_s"] >= 30.0  # the operator's whole 2 / 3.5 / 2 N hold, without switching
    assert 0.80 <= m["hfcs_ratio"] <= 0.95  # paper 0.88 and 0.936; the linear model predicts ~0.89
    assert 0.60 <= m["lfcs_ratio"] <= 0.90  # paper 0.75 and 0.82; k_m2 / k_e = 0.75
    assert m["force_mae_n"] <= 0.36  # paper 0.33 and 0.36
    assert m["max_fe_n"] < 5.5
    assert m["fh_heart_amplitude_n"] < 0.05  # the operator feels no heartbeat


def test_without_compensation_the_operator_feels_the_heartbeat(tmp_path: Path) -> None:
    """The same experiment with direct force reflection: the operator's force carries the heart's
    motion at least 10x more strongly (the paper's central claim, measured on f_h)."""
    common = ("--backend", "sim", "--set", "duration_s=30")
    compensated = _run(tmp_path / "c", "configs/exp_mva.yaml", *common)
    baseline = _run(tmp_path / "b", "configs/exp_mva.yaml", *common, "--set", "controller.scheme=direct_force_reflection")
    # with compensation a few touches before contact is firm; without, contact is lost beat after
    # beat (about 27 heartbeats after the approach)
    assert compensated["contact_episodes"] <= 5 and baseline["contact_episodes"] >= 20
    assert baseline["fh_heart_amplitude_n"] >= 10.0 * compensated["fh_heart_amplitude_n"]


def test_the_contact_loop_roots_are_those_of_the_hand_built_characteristic_polynomial() -> None:
    """A mass-damper slave (x/u = 1 / (m s^2 + b s)) under PD on a pure spring k_e: the loop is
    (m_r s^2 + c_r s + k_r)(m s^2 + (b + Kd) s + Kp) + k_e (Kd s + Kp) = 0."""
    import numpy as np

    from teleop.stability import contact_loop_roots

    m, b, kp, kd, ke, model = 0.3, 5.0, 1000.0, 20.0, 364.0, (0.02, 1.4, 50.0)
    expected = np.roots(np.polyadd(np.polymul(model, [m, b + kd, kp]), np.polymul([ke], [kd, kp])))
    got = contact_loop_roots(((1.0,), (m, b, 0.0)), kp, 0.0, kd, model, ((ke,), (1.0,)))
    assert sorted(got, key=lambda r: (r.real, r.imag)) == pytest.approx(sorted(expected, key=lambda r: (r.real, r.imag)))


def test_a_heavy_tissue_layer_makes_the_contact_loop_unstable_as_its_roots_say(tmp_path: Path) -> None:
    """The README's reason for the 20 g layer: the roots say unstable at 0.25 kg, and the run
    agrees (the slave bounces off the tissue and never settles), while the shipped layer settles."""
    from sim_backends.quanser import QuanserConfig, SimQuanserPlanar
    from sim_backends.tissue import TissueConfig
    from teleop.stability import contact_loop_roots

    plant = SimQuanserPlanar.nominal_transfer_function(QuanserConfig(axes=["x"]), "x")
    for mass, damping, stable in ((0.02, 20.0, True), (0.25, 4.0, False)):
        tissue = TissueConfig(touched_by="s", stiffness_n_per_m=400, mass_kg=mass, contact_stiffness_n_per_m=4000,
                              contact_damping_ns_per_m=damping)
        roots = contact_loop_roots(plant, 1000, 0, 20, (0.02, 1.4, 50), tissue.force_per_displacement())
        assert bool(roots.real.max() < 0) == stable
    out = tmp_path / "heavy"
    main(["run", "configs/exp_mva.yaml", "--backend", "sim", "--out", str(out), "--no-progress", "--no-plots",
          "--set", "duration_s=20", "--set", "world.tissue.mass_kg=0.25", "--set", "world.tissue.contact_damping_ns_per_m=4"])
    heavy = json.loads((out / "metrics.json").read_text())
    assert heavy["contact_episodes"] > 10 and heavy["firm_contact_s"] < 1.0
