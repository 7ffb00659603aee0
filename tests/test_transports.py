"""The transports as the service assembles them (drivers/transport.py): configs/vcan_cia402.yaml runs
the slave over CANopen and its sensor over a simulated Net F/T box; the recorded traffic is standard
CANopen; each recording gets what decodes it; the checks across devices; `teleop probe`."""

from __future__ import annotations

import copy
import json
import uuid
from collections import Counter
from pathlib import Path

import can
import canopen
import pytest
import yaml

from drivers.transport import transport_classes
from sim_backends.netft_box import NetFTBox
from teleop.cli import EXIT_INVALID_CONFIG, EXIT_OK, main
from teleop.config import ConfigError, load_config
from teleop.service import Service

ROOT = Path(__file__).resolve().parents[1]
CIA402 = ROOT / "configs" / "vcan_cia402.yaml"
HARDWARE = ROOT / "configs" / "hardware_canopen.example.yaml"
CYCLES = 100


def _own_buses() -> list[str]:
    """Overrides that give this test's run virtual buses of its own, recording both."""
    tag = uuid.uuid4().hex
    return [f"buses.can0.channel=cia-{tag}-drives", "buses.can0.record=can0.log",
            f"buses.can1.channel=cia-{tag}-teleop", "buses.can1.record=can1.log"]


def _run(out: Path, cycles: int = CYCLES) -> Service:
    loaded = load_config(CIA402, [f"duration_s={cycles / 1000}", *_own_buses()])
    with Service(loaded, output_dir=out) as service:
        service.run(out / "telemetry.csv")
    return service


@pytest.fixture(scope="module")
def cia402_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Service]:
    out = tmp_path_factory.mktemp("cia402")
    return out, _run(out)


def test_every_transport_of_the_config_is_assembled(cia402_run):
    _, service = cia402_run
    assert sorted(t.name for t in service.transports) == ["can", "canopen", "netft"]
    health = service.health()
    assert {"firmware", "canopen_firmware", "netft_boxes"} <= set(health)
    # one RDT record per control cycle reached the driver, none lost, reordered or rejected
    sensor = health["slave_sensor"].counters
    assert sensor["rx_ok"] >= CYCLES and sensor.get("rx_lost", 0) == sensor.get("rx_reordered", 0) == 0
    assert sensor.get("rx_rejected", 0) == 0 and not health["slave_sensor"].faults
    assert not health["slave_robot"].faults and service.result.safety_state == "ok"


def test_the_recorded_drive_traffic_is_standard_canopen(cia402_run):
    out, _ = cia402_run
    frames = list(can.LogReader(str(out / "can0.log")))
    ids = Counter(f.arbitration_id for f in frames)
    # NMT: the host starts both drives (command 0x01 to node 1 and 2)
    starts = {bytes(f.data) for f in frames if f.arbitration_id == 0x000}
    assert {b"\x01\x01", b"\x01\x02"} <= starts
    # one CiA 301 SYNC per cycle, without data
    syncs = [f for f in frames if f.arbitration_id == 0x080]
    assert len(syncs) == CYCLES and all(len(f.data) == 0 for f in syncs)
    for node in (1, 2):
        # SDO at configure: requests to 0x600 + id, answers from 0x580 + id, 8 bytes each
        assert ids[0x600 + node] >= 10 and ids[0x600 + node] == ids[0x580 + node]
        # PDOs each cycle: both TPDOs exactly once per SYNC, the RPDO (the command) every cycle
        assert ids[0x180 + node] == ids[0x280 + node] == CYCLES
        assert ids[0x200 + node] >= CYCLES
        # heartbeats: operational (0x05) once the run is going
        beats = [f for f in frames if f.arbitration_id == 0x700 + node]
        assert beats and beats[-1].data[0] == 0x05
    # nothing but CANopen on this bus: NMT, SYNC, EMCY/TPDO/RPDO/SDO/heartbeat ranges of nodes 1 and 2
    allowed = {0x000, 0x080} | {base + n for base in (0x080, 0x180, 0x200, 0x280, 0x580, 0x600, 0x700) for n in (1, 2)}
    assert set(ids) <= allowed, sorted(hex(i) for i in set(ids) - allowed)


def test_each_recording_gets_what_decodes_it(cia402_run):
    out, _ = cia402_run
    for node in (1, 2):  # the CANopen bus: each drive's EDS
        eds = out / f"can0.node{node}.eds"
        od = canopen.import_od(str(eds), node)
        assert 0x6041 in od and 0x6071 in od
    assert not (out / "can0.dbc").exists()  # a DBC would not describe CANopen's objects
    # the teleop bus: its network DBC decodes every recorded frame
    import cantools

    db = cantools.database.load_file(str(out / "can1.dbc"))
    for frame in can.LogReader(str(out / "can1.log")):
        db.decode_message(frame.arbitration_id, bytes(frame.data))


def test_a_lockstep_run_over_canopen_and_udp_is_deterministic(tmp_path):
    first, second = tmp_path / "a", tmp_path / "b"
    for out in (first, second):
        out.mkdir()
        _run(out, cycles=300)
    assert (first / "telemetry.csv").read_bytes() == (second / "telemetry.csv").read_bytes()


def test_the_simulation_alone_runs_the_same_devices(tmp_path):
    loaded = load_config(CIA402, ["duration_s=0.2"], simulate=True)
    assert loaded.transport_classes == []
    with Service(loaded) as service:
        result = service.run(None)
    assert result.cycles == 200 and result.safety_state == "ok"


# -- the checks across devices ----------------------------------------------------------------
def _raw(path: Path) -> dict:
    return yaml.safe_load(path.read_text())


def _issues(raw: dict) -> list[str]:
    with pytest.raises(ConfigError) as caught:
        load_config(raw)
    return [str(issue) for issue in caught.value.issues]


def test_two_protocols_on_one_bus_are_refused_naming_both():
    raw = _raw(CIA402)
    raw["devices"]["slave_robot"]["bus"] = "can1"
    issues = _issues(raw)
    assert any(i.startswith("devices.") and "carries" in i and "canopen" in i and "can" in i for i in issues), issues


def test_two_drives_at_one_node_id_on_a_bus_are_refused():
    raw = _raw(CIA402)
    other = copy.deepcopy(raw["devices"]["slave_robot"])
    raw["devices"]["spare_arm"] = other
    issues = _issues(raw)
    assert any(i.startswith("devices.spare_arm.drives.0.node_id") and "slave_robot" in i for i in issues), issues


def test_two_devices_at_one_net_ft_box_are_refused():
    raw = _raw(HARDWARE)
    raw["devices"]["spare_sensor"] = {k: v for k, v in raw["devices"]["slave_sensor"].items() if k != "simulated"}
    issues = _issues(raw)
    assert any(i.startswith("devices.spare_sensor.port") and "192.168.1.1:49152" in i for i in issues), issues


def test_every_transport_names_itself_and_carries_a_config_type():
    names = [t.name for t in transport_classes()]
    assert names == ["can", "canopen", "netft"] and len(set(names)) == len(names)


def test_the_hardware_example_validates_without_its_hardware(capsys):
    assert main(["validate", str(HARDWARE)]) == EXIT_OK
    out = capsys.readouterr().out
    assert "valid" in out and "bus can1" in out


def test_bus_load_counts_the_canopen_frames(capsys):
    assert main(["bus-load", str(CIA402)]) == EXIT_OK
    out = capsys.readouterr().out
    can0 = out[out.index("bus can0"):]
    # SYNC + 3 PDOs per drive per cycle at 1 kHz, two heartbeats at 50 Hz
    assert "total: 7100 frames/s" in can0
    for name in ("SYNC", "RPDO1 control+target", "TPDO1 status+position", "TPDO2 velocity+torque", "Heartbeat"):
        assert name in can0


# -- teleop probe -------------------------------------------------------------------------------
def test_probe_reads_a_simulated_sensor_behind_its_box(capsys):
    assert main(["probe", str(CIA402), "slave_sensor", "--samples", "5", "--json",
                 "--set", f"buses.can0.channel=probe-{uuid.uuid4().hex}"]) == EXIT_OK
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 5
    rows = [json.loads(line) for line in lines]
    assert all(set(r) == {"t_s", "fx", "fy", "fz", "tx", "ty", "tz"} for r in rows)
    assert [r["t_s"] for r in rows] == pytest.approx([0.0, 0.001, 0.002, 0.003, 0.004])


def test_probe_reads_the_drives_in_cartesian_units(capsys):
    assert main(["probe", str(CIA402), "slave_robot", "--samples", "3",
                 "--set", f"buses.can0.channel=probe-{uuid.uuid4().hex}"]) == EXIT_OK
    header, *rows = capsys.readouterr().out.splitlines()
    assert header.split() == ["t_s", "x_m", "y_m", "x_m_s", "y_m_s"] and len(rows) == 3
    assert all(abs(float(v)) < 0.1 for row in rows for v in row.split()[1:3])  # inside the workspace


def test_probe_opens_a_hardware_device_alone(tmp_path, capsys):
    """A Net F/T device without a simulated: section is a hardware device: probe opens it alone (no
    bus of the configuration is touched, no world runs) and reads what the box sends."""
    raw = _raw(HARDWARE)
    with NetFTBox((1.5, -2.0, 10.0, 0.1, -0.2, 0.05), 1e6, 1e6, "127.0.0.1", 0) as box:
        sensor = raw["devices"]["slave_sensor"]
        # a first read waits up to 1 s for the box's first record (its thread shares this process, and
        # a loaded machine may not run it within the 50 ms a control loop would wait)
        sensor.update(host="127.0.0.1", port=box.port, receive_timeout_s=1.0)
        del sensor["simulated"]
        config = tmp_path / "hw.yaml"
        config.write_text(yaml.safe_dump(raw))
        import threading

        stop = threading.Event()
        server = threading.Thread(target=box.serve, args=(2000.0, 5.0, stop), daemon=True)
        server.start()
        try:
            code = main(["probe", str(config), "slave_sensor", "--samples", "4", "--json"])
        finally:
            stop.set()
            server.join(timeout=5)
    assert code == EXIT_OK
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(rows) == 4
    for row in rows:
        assert [row[k] for k in ("fx", "fy", "fz", "tx", "ty", "tz")] == pytest.approx([1.5, -2.0, 10.0, 0.1, -0.2, 0.05])


def test_probe_of_an_unknown_device_is_one_message(capsys):
    assert main(["probe", str(CIA402), "gripper"]) == EXIT_INVALID_CONFIG
    err = capsys.readouterr().err
    assert "'gripper' is not under devices" in err and "Traceback" not in err


def test_position_limits_beyond_the_five_bars_workspace_are_refused():
    raw = _raw(CIA402)
    raw["devices"]["slave_robot"]["position_limits_m"] = [[-0.1, 0.1], [-0.1, 0.3]]  # y up to 0.51 m from the motors
    issues = _issues(raw)
    assert any(i.startswith("devices.slave_robot.position_limits_m") and "singularity" in i for i in issues), issues


def test_the_canopen_bus_load_is_the_frames_worked_out_by_hand():
    # worst-case classic frames (drivers/can/busload.py): 0 bytes 55 bits, 1 byte 65, 4 bytes 95, 6 bytes 115
    per_cycle_bits = 55 + 2 * (95 + 115 + 115)  # SYNC; per drive RPDO1 (4 bytes), TPDO1 and TPDO2 (6 bytes)
    heartbeats_bits_per_s = 2 * 50 * 65
    expected = (1000 * per_cycle_bits + heartbeats_bits_per_s) / 1e6
    assert load_config(CIA402).bus_loads["can0"].utilization == pytest.approx(expected, rel=1e-12)
    assert load_config(HARDWARE).bus_loads["can1"].utilization == pytest.approx(expected, rel=1e-12)


def test_the_net_ft_box_delivers_each_cycles_sample_in_that_cycle(cia402_run, tmp_path):
    """Over the loopback box the slave's force is the simulated Gamma's reading of the same cycle, as
    in-process (to the box's counts, 1e-6 N): a record read a cycle late would show as a lag."""
    out, _ = cia402_run
    import polars as pl

    loaded = load_config(CIA402, [f"duration_s={CYCLES / 1000}"], simulate=True)
    with Service(loaded) as service:
        service.run(tmp_path / "telemetry.csv")
    over_udp = pl.read_csv(out / "telemetry.csv")["tissue_force_x_n"].to_numpy()
    in_process = pl.read_csv(tmp_path / "telemetry.csv")["tissue_force_x_n"].to_numpy()
    # before the slave moves far the two runs see the same world; the noise makes every sample differ
    assert len(set(in_process[:20])) > 10
    assert abs(over_udp[:20] - in_process[:20]).max() <= 2e-6


def test_validate_writes_no_file(tmp_path, monkeypatch):
    """`teleop validate` opens the virtual buses to build the simulated side, but records nothing:
    no recording, DBC or EDS appears where it runs."""
    monkeypatch.chdir(tmp_path)
    assert main(["validate", str(CIA402), "--set", "buses.can0.record=can0.blf", "--set", "buses.can1.record=can1.blf"]) == EXIT_OK
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("config", sorted((ROOT / "configs").glob("*.yaml")), ids=lambda path: path.name)
def test_the_transports_found_for_a_configuration_are_those_that_carry_its_devices(config):
    """transports_for imports only the transports whose device model is imported
    (drivers.transport.CARRIED_CONFIGS): the same transports as asking every one of them."""
    from drivers.transport import CARRIED_CONFIGS, TRANSPORTS, transports_for

    loaded = load_config(config)
    configs = list(loaded.devices.values())
    assert transports_for(configs) == [t for t in transport_classes() if any(t.carries(c) for c in configs)]
    assert list(CARRIED_CONFIGS) == list(TRANSPORTS)
    for transport in transport_classes():  # carries is an isinstance of the model CARRIED_CONFIGS names
        module, _, name = CARRIED_CONFIGS[transport.name].partition(":")
        model = getattr(__import__(module, fromlist=[name]), name)
        assert all(transport.carries(c) == isinstance(c, model) for c in configs)


def test_a_run_without_a_bus_imports_neither_python_can_nor_cantools_nor_canopen():
    """A fresh process that loads, builds and runs configs/sim_mva.yaml for a few cycles; a bus
    configuration imports them (drivers.can is imported name by name)."""
    import subprocess
    import sys

    script = """
import sys
from teleop.config import load_config
from teleop.service import Service
loaded = load_config(sys.argv[1], ["duration_s=0.001"])
with Service(loaded) as service:
    service.run()
print(sorted(m for m in ("can", "cantools", "canopen", "drivers.can.bus", "drivers.can.protocol") if m in sys.modules))
import drivers.can
assert sorted(drivers.can.__all__) == sorted(drivers.can._SOURCES)
assert all(getattr(drivers.can, name) is not None for name in drivers.can.__all__)
print(sorted(m for m in ("can", "cantools") if m in sys.modules))
"""
    done = subprocess.run([sys.executable, "-c", script, str(ROOT / "configs" / "sim_mva.yaml")],
                          capture_output=True, text=True, timeout=120, check=True)
    assert done.stdout.splitlines() == ["[]", "['can', 'cantools']"], done.stdout + done.stderr
    loaded = load_config(ROOT / "configs" / "vcan_mva.yaml")
    assert [t.name for t in loaded.transport_classes] == ["can"]
