"""CAN in the run configuration: buses, simulated: sections, bus-load refusal, --backend sim, bus-load CLI."""

from pathlib import Path

import pytest
import yaml

from teleop.cli import main
from teleop.config import BUS_LOAD_WARNING, ConfigError, as_simulation, load_config

ROOT = Path(__file__).resolve().parents[1]
VCAN = ROOT / "configs" / "vcan_mva.yaml"
HARDWARE = ROOT / "configs" / "hardware_socketcan.example.yaml"


def _issues(overrides: list[str], config: Path = VCAN) -> dict[str, str]:
    with pytest.raises(ConfigError) as info:
        load_config(config, overrides)
    return {issue.path: issue.message for issue in info.value.issues}


def test_a_bus_name_that_is_not_declared_is_refused_at_the_device():
    issues = _issues(["devices.slave_robot.bus=can7"])
    assert "devices.slave_robot.bus" in issues
    assert "can7" in issues["devices.slave_robot.bus"] and "can0" in issues["devices.slave_robot.bus"]


def test_a_device_on_a_virtual_bus_needs_a_simulated_section():
    raw = yaml.safe_load(VCAN.read_text())
    del raw["devices"]["heart_tracker"]["simulated"]
    with pytest.raises(ConfigError) as info:
        load_config(raw)
    [issue] = info.value.issues
    assert issue.path == "devices.heart_tracker" and "simulated" in issue.message


def test_a_simulated_section_of_another_interface_is_refused():
    issues = _issues(["devices.master_sensor.simulated.backend=sim.phantom",
                      "devices.master_sensor.simulated.mounted_on=null"])
    assert "devices.master_sensor.simulated.backend" in issues
    assert "ForceSensor" in issues["devices.master_sensor.simulated.backend"]


def test_a_simulated_section_is_validated_by_its_backend():
    issues = _issues(["devices.slave_sensor.simulated.sample_rate_hz=800"])
    assert "devices.slave_sensor.simulated" in issues
    assert "filter_cutoff_hz" in issues["devices.slave_sensor.simulated"]


def test_an_overloaded_bus_is_refused_with_its_utilization():
    issues = _issues(["controller.rate_hz=10000", "world.physics_rate_hz=10000"])
    message = issues["buses.can0"]
    assert "overloaded" in message and "495.0%" in message


def test_a_bus_above_the_warning_level_validates_with_a_warning():
    loaded = load_config(VCAN, ["controller.rate_hz=1500", "world.physics_rate_hz=15000"])
    assert BUS_LOAD_WARNING < loaded.bus_loads["can0"].utilization <= 1.0
    [warning] = loaded.warnings
    assert warning.startswith("buses.can0:") and "74.5%" in warning


def test_the_shipped_can_configs_load_without_warnings():
    for config in (VCAN, HARDWARE):
        loaded = load_config(config)
        assert loaded.warnings == ()
        assert all(load.utilization < BUS_LOAD_WARNING for load in loaded.bus_loads.values())


def test_the_rate_check_uses_the_simulated_model_of_a_can_robot():
    issues = _issues(["controller.master.pid.kp=125", "controller.master.pid.ki=9.21", "controller.master.pid.kd=0.0103"])
    assert "pole radius" in issues["controller.rate_hz"] and "sim.phantom" in issues["controller.rate_hz"]


def test_as_simulation_puts_every_device_on_its_simulated_backend_and_drops_the_buses():
    raw = yaml.safe_load(VCAN.read_text())
    sim = as_simulation(raw)
    assert "buses" not in sim
    for name, section in raw["devices"].items():
        assert sim["devices"][name] == section["simulated"]
    assert sim["controller"] == raw["controller"] and sim["world"] == raw["world"]
    assert "buses" in raw  # the input is left alone


def test_as_simulation_refuses_a_bus_device_without_a_simulated_section():
    raw = yaml.safe_load(HARDWARE.read_text())
    del raw["devices"]["slave_sensor"]["simulated"]
    with pytest.raises(ConfigError) as info:
        as_simulation(raw)
    assert [issue.path for issue in info.value.issues] == ["devices.slave_sensor"]


def test_validate_with_backend_sim(capsys):
    assert main(["validate", str(HARDWARE), "--backend", "sim"]) == 0
    out = capsys.readouterr().out
    assert "valid" in out and "bus" not in out


def test_bus_load_prints_every_frame_and_the_total(capsys):
    assert main(["bus-load", str(VCAN)]) == 0
    out = capsys.readouterr().out
    for frame in ("Sync_FD", "RobotState_X_FD", "PhantomCommand_X_FD", "Wrench_FD", "TrackerPosition_X_FD", "Heartbeat_FD"):
        assert frame in out
    assert "utilization 49.7%" in out


def test_bus_load_prints_the_tables_of_an_overloaded_config_and_exits_2(capsys):
    assert main(["bus-load", str(VCAN), "--set", "controller.rate_hz=10000", "--set", "world.physics_rate_hz=10000"]) == 2
    captured = capsys.readouterr()
    assert "utilization 495.0%" in captured.out and "overloaded" in captured.err


# -- the README's bus-load figures, by hand -----------------------------------------------------
# Worst-case CAN FD frame (11-bit id, bit-rate switch), ISO 11898-1:2015 with the stuffing rules in
# drivers/can/busload.py: 34 bits at the nominal rate (17 arbitration bits + 4 stuff bits + 13 of
# CRC delimiter, ACK, EOF and interframe space); at the data rate 5 + 8n + dynamic stuff bits + 4 +
# CRC (17 or 21) + fixed stuff bits. Worked out by hand for the payloads of teleop.dbc:
#   2 bytes (Sync):              5 + 16 +  5 + 4 + 17 + 6 =  53 bits
#   4 bytes (Heartbeat):         5 + 32 +  9 + 4 + 17 + 6 =  73 bits
#   6 bytes (commands, tracker): 5 + 48 + 13 + 4 + 17 + 6 =  93 bits
#   12 bytes (RobotState):       5 + 96 + 25 + 4 + 17 + 6 = 153 bits
#   20 bytes (Wrench):          5 + 160 + 41 + 4 + 21 + 7 = 238 bits
# At 1 Mbit/s nominal and 5 Mbit/s data, a frame takes 34 us + data bits / 5 (us):
US = {"sync": 34 + 53 / 5, "heartbeat": 34 + 73 / 5, "six": 34 + 93 / 5, "state": 34 + 153 / 5, "wrench": 34 + 238 / 5}


def test_vcan_mva_bus_load_matches_the_hand_calculation():
    # one bus, 1 kHz: SYNC, 2 robot states, 2 commands, 2 wrenches, 1 tracker frame; 5 heartbeats at 10 Hz
    per_cycle_us = US["sync"] + 2 * US["state"] + 2 * US["six"] + 2 * US["wrench"] + US["six"]
    expected = 1000 * per_cycle_us * 1e-6 + 5 * 10 * US["heartbeat"] * 1e-6
    assert expected == pytest.approx(0.49723, abs=1e-5)  # 49.7%
    assert load_config(VCAN).bus_loads["can0"].utilization == pytest.approx(expected, rel=1e-12)


def test_hardware_example_bus_loads_match_the_hand_calculation():
    loads = load_config(HARDWARE).bus_loads
    # can0: SYNC, the PHANToM's 2 states + 2 commands (x, y), the JR3's wrench; 2 heartbeats
    can0 = 1000 * (US["sync"] + 2 * US["state"] + 2 * US["six"] + US["wrench"]) * 1e-6 + 2 * 10 * US["heartbeat"] * 1e-6
    # can1: SYNC, the Quanser's 2 states + 2 commands, the ATI's wrench, the tracker; 3 heartbeats
    can1 = 1000 * (US["sync"] + 2 * US["state"] + 2 * US["six"] + US["wrench"] + US["six"]) * 1e-6 + 3 * 10 * US["heartbeat"] * 1e-6
    assert loads["can0"].utilization == pytest.approx(can0, rel=1e-12)
    assert loads["can1"].utilization == pytest.approx(can1, rel=1e-12)
    assert (round(100 * can0, 1), round(100 * can1, 1)) == (36.2, 41.5)


# -- extends: and faults: ---------------------------------------------------------------------------
def test_extends_merges_mappings_over_the_base_and_replaces_the_rest(tmp_path):
    (tmp_path / "child.yaml").write_text(
        f"extends: {VCAN}\nname: child\nduration_s: 2.0\ncontroller: {{force_scale: 0.8}}\n"
        "faults:\n  - {kind: drop, device: slave_sensor, at_s: 1.0, probability: 0.5}\n")
    loaded = load_config(tmp_path / "child.yaml")
    base = load_config(VCAN)
    assert loaded.run.name == "child" and loaded.run.duration_s == 2.0
    assert loaded.run.controller.force_scale == 0.8
    assert loaded.run.controller.rate_hz == base.run.controller.rate_hz  # merged, not replaced
    assert loaded.run.controller.slave == base.run.controller.slave
    assert [f.kind for f in loaded.run.faults] == ["drop"]
    assert "extends" not in loaded.raw


def test_extends_a_missing_file_is_refused_at_extends(tmp_path):
    (tmp_path / "child.yaml").write_text("extends: nowhere.yaml\nname: child\n")
    with pytest.raises(ConfigError) as info:
        load_config(tmp_path / "child.yaml")
    assert [issue.path for issue in info.value.issues] == ["extends"]


@pytest.mark.parametrize("fault, message", [
    ("{kind: drop, device: nobody, at_s: 1.0}", "not under devices"),
    ("{kind: freeze, device: slave_robot, at_s: 1.0}", "simulated force sensor"),
    ("{kind: corrupt, device: slave_sensor, at_s: 2.0, until_s: 1.0}", "must be after at_s"),
    ("{kind: nan, device: slave_sensor, at_s: 1.0, probability: 0.5}", "probability applies"),
])
def test_a_fault_that_cannot_happen_is_refused_naming_it(fault, message):
    with pytest.raises(ConfigError) as info:
        load_config(VCAN, [f"faults=[{fault}]"])
    assert any(issue.path.startswith("faults.0") and message in issue.message for issue in info.value.issues), info.value


def test_a_frame_fault_needs_a_device_behind_a_simulated_node():
    with pytest.raises(ConfigError) as info:
        load_config(ROOT / "configs" / "sim_mva.yaml", ["faults=[{kind: drop, device: slave_sensor, at_s: 1.0}]"])
    [issue] = info.value.issues
    assert issue.path == "faults.0.device" and "virtual bus" in issue.message
    # a sensor fault on an in-process simulated sensor is fine
    load_config(ROOT / "configs" / "sim_mva.yaml", ["faults=[{kind: nan, device: slave_sensor, at_s: 1.0}]"])


def test_bus_load_of_a_config_without_can(capsys):
    assert main(["bus-load", str(ROOT / "configs" / "sim_mva.yaml")]) == 0
    assert "no device is on a CAN bus" in capsys.readouterr().out


def test_a_retreat_shorter_than_the_heart_travel_is_refused():
    issues = _issues(["safety.retreat_distance_m=0.008"])  # the heart travels 2 x 5 mm
    assert "safety.retreat_distance_m" in issues and "0.01" in issues["safety.retreat_distance_m"]
    load_config(VCAN, ["safety.retreat_distance_m=0.008", "safety.enabled=false"])  # no supervisor, no retreat
