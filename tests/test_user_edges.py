"""What a careless or hostile user meets: every mistake is exit 2 and one message naming the file,
field or option and the rule; no result of an earlier run is overwritten or mixed with another's;
a truncated recording is never reported over the run's own metrics."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from teleop import results
from teleop.cli import EXIT_INVALID_CONFIG, EXIT_OK, _parser, main

ROOT = Path(__file__).resolve().parents[1]
EXP = ROOT / "configs" / "exp_mva.yaml"  # 1 kHz: short runs are quick
VCAN = ROOT / "configs" / "vcan_mva.yaml"
SHORT = ["--backend", "sim", "--set", "duration_s=0.2", "--no-progress", "--no-plots"]


def fingerprint(directory: Path) -> dict[str, str]:
    """Every file under ``directory`` with its content hash and modification time."""
    return {str(p.relative_to(directory)): f"{hashlib.sha256(p.read_bytes()).hexdigest()} {p.stat().st_mtime_ns}"
            for p in sorted(directory.rglob("*")) if p.is_file()}


def refused(capsys: pytest.CaptureFixture[str], argv: list[str], *expected: str) -> str:
    """Run the CLI; assert exit 2, no traceback, and every ``expected`` text in its message."""
    code = main(argv)
    err = capsys.readouterr().err
    assert code == EXIT_INVALID_CONFIG, err
    assert "Traceback" not in err
    for text in expected:
        assert text in err, err
    return err


@pytest.fixture(scope="module")
def earlier_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("earlier") / "run"
    assert main(["run", str(EXP), "--out", str(out), *SHORT]) == EXIT_OK
    return out


# -- configuration files and values ------------------------------------------------------------------
@pytest.mark.parametrize("command", ["validate", "run", "study", "bus-load"])
def test_a_binary_config_is_refused_by_every_command(tmp_path, capsys, command):
    config = tmp_path / "binary.yaml"
    config.write_bytes(bytes(range(256)) * 4)
    refused(capsys, [command, str(config)], str(config), "not UTF-8")


def test_a_malformed_set_value_names_the_path(capsys):
    refused(capsys, ["validate", str(EXP), "--set", "duration_s=[1,2"], "duration_s", "not valid YAML")


@pytest.mark.parametrize("override, field", [
    ("controller.rate_hz=.inf", "controller.rate_hz"),
    ("duration_s=.inf", "duration_s"),
    ("world.heart.frequency_rad_s=.inf", "world.heart.frequency_rad_s"),
    ("world.noise.variance_n2=.inf", "world.noise.variance_n2"),
    ("world.heart.amplitude_m=.nan", "world.heart.amplitude_m"),
    ("devices.slave_sensor.simulated.bias=[0, 0, .inf, 0, 0, 0]", "devices.slave_sensor.simulated.bias.2"),
    ("faults=[{kind: drop, device: slave_sensor, at_s: .inf}]", "faults.0.at_s"),
])
def test_a_non_finite_number_is_refused_at_its_field(capsys, override, field):
    err = refused(capsys, ["validate", str(VCAN), "--set", override], field, "finite")
    assert "retreat" not in err  # the infinite heart amplitude used to be reported as a retreat problem


def test_a_boolean_where_a_number_is_meant_is_refused(capsys):
    refused(capsys, ["validate", str(EXP), "--set", "world.heart.amplitude_m=true"], "world.heart.amplitude_m", "boolean")
    refused(capsys, ["validate", str(EXP), "--set", "controller.master.pid.kp=false"], "controller.master.pid.kp", "boolean")


@pytest.mark.parametrize("override, field", [
    ("controller.rate_hz=1e-300", "controller.rate_hz"),
    ("controller.rate_hz=1e12", "controller.rate_hz"),
    ("duration_s=1e-9", "duration_s"),
    ("duration_s=1e300", "duration_s"),
    ("world.physics_rate_hz=1e12", "world.physics_rate_hz"),
])
def test_an_absurd_rate_or_duration_is_refused_before_anything_runs(capsys, override, field):
    refused(capsys, ["validate", str(EXP), "--set", override], field)


def test_an_extends_cycle_is_called_a_cycle(tmp_path, capsys):
    (tmp_path / "a.yaml").write_text("extends: b.yaml\nname: a\n")
    (tmp_path / "b.yaml").write_text("extends: a.yaml\nname: b\n")
    refused(capsys, ["validate", str(tmp_path / "a.yaml")], "extends", "cycle", "a.yaml -> b.yaml -> a.yaml")


def test_an_unstable_rate_names_the_lowest_stable_one_and_high_rates_stay_stable(capsys):
    sim = ROOT / "configs" / "sim_mva.yaml"
    refused(capsys, ["validate", str(sim), "--set", "controller.rate_hz=1000", "--set", "world.physics_rate_hz=10000"],
            "controller.rate_hz", "the lowest stable rate is 7945 Hz")
    # above 10 kHz the paper's gains stay stable (the pole radius tends to the continuous loop's)
    assert main(["validate", str(sim), "--set", "controller.rate_hz=100000",
                 "--set", "world.physics_rate_hz=100000"]) == EXIT_OK, capsys.readouterr().err


def test_a_negative_seed_is_refused_by_name(capsys):
    refused(capsys, ["run", str(EXP), "--seed", "-1", *SHORT], "--seed")
    refused(capsys, ["validate", str(EXP), "--set", "seed=-1"], "seed")


def test_a_simulated_device_without_a_world_is_refused_at_validate(capsys):
    refused(capsys, ["validate", str(ROOT / "configs" / "sim_mva.yaml"), "--set", "world=null"],
            "devices.", "world")


def test_two_devices_at_one_node_id_are_refused_naming_both_and_the_id(capsys):
    refused(capsys, ["validate", str(VCAN), "--set", "devices.slave_robot.node_id=1"],
            "devices.slave_robot.node_id", "master_robot", "0x601")
    refused(capsys, ["bus-load", str(VCAN), "--set", "devices.heart_tracker.node_id=4"],
            "devices.heart_tracker.node_id", "slave_sensor")


# -- results directories ------------------------------------------------------------------------------
def test_a_run_into_a_directory_that_holds_a_run_is_refused_and_changes_nothing(earlier_run, capsys):
    before = fingerprint(earlier_run)
    refused(capsys, ["run", str(EXP), "--out", str(earlier_run), *SHORT], "--out", "--force")
    assert fingerprint(earlier_run) == before


def test_force_replaces_a_run_without_mixing_the_two(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(EXP), "--out", str(out), *SHORT]) == EXIT_OK
    (out / "can0.blf").write_bytes(b"from the first run")  # a file the second run does not write
    assert main(["run", str(EXP), "--out", str(out), "--force", *SHORT, "--set", "seed=7"]) == EXIT_OK
    assert not (out / "can0.blf").exists()
    assert "seed: 7" in (out / "config.resolved.yaml").read_text()


def test_force_never_deletes_a_directory_that_is_not_a_run(tmp_path, capsys):
    precious = tmp_path / "thesis"
    precious.mkdir()
    (precious / "chapter1.tex").write_text("...")
    before = fingerprint(precious)
    refused(capsys, ["run", str(EXP), "--out", str(precious), "--force", *SHORT], "not a run's", "chapter1.tex")
    assert fingerprint(precious) == before


@pytest.mark.parametrize("where", ["a file", "under a file", "unwritable"])
@pytest.mark.parametrize("command", ["run", "study"])
def test_an_out_that_cannot_be_written_is_one_message(tmp_path, capsys, where, command):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    out = {"a file": blocker, "under a file": blocker / "run", "unwritable": Path("/proc/teleop-test")}[where]
    config = EXP if command == "run" else ROOT / "configs" / "study_line.yaml"
    argv = [command, str(config), "--out", str(out), "--backend", "sim", "--no-progress"]
    err = refused(capsys, argv, "--out", str(out))
    assert "trials.jsonl" not in err  # the study never got to write one


# -- report ---------------------------------------------------------------------------------------------
def copy_run(run: Path, to: Path) -> Path:
    to.mkdir()
    for path in run.iterdir():
        (to / path.name).write_bytes(path.read_bytes())
    return to


@pytest.mark.parametrize("damage", ["partial last row", "header only", "rows missing"])
def test_report_refuses_a_truncated_recording_in_place_and_reports_it_elsewhere(earlier_run, tmp_path, capsys, damage):
    run = copy_run(earlier_run, tmp_path / "run")
    telemetry = run / "telemetry.csv"
    lines = telemetry.read_bytes().splitlines(keepends=True)
    damaged = {"partial last row": b"".join(lines[:-1]) + lines[-1][:10],
               "header only": lines[0],
               "rows missing": b"".join(lines[:100])}[damage]
    telemetry.write_bytes(damaged)
    before = fingerprint(run)
    refused(capsys, ["report", str(run), "--no-plots"], str(telemetry), "--out")
    assert fingerprint(run) == before
    code = main(["report", str(run), "--no-plots", "--out", str(tmp_path / "fragment")])
    if damage == "header only":
        assert code == EXIT_INVALID_CONFIG  # nothing to report on
        return
    assert code == EXIT_OK, capsys.readouterr().err
    assert fingerprint(run) == before
    fragment = json.loads((tmp_path / "fragment" / "metrics.json").read_text())
    assert fragment["cycles"] == (99 if damage == "rows missing" else len(lines) - 2)


@pytest.mark.parametrize("name, content", [
    ("run.json", "{not json"),
    ("config.resolved.yaml", "controller: [unclosed"),
    ("config.resolved.yaml", "name: 3\n"),
    ("safety.json", "[1, 2]"),
])
def test_report_on_a_corrupt_record_is_a_message(earlier_run, tmp_path, capsys, name, content):
    run = copy_run(earlier_run, tmp_path / "run")
    (run / name).write_text(content)
    before = fingerprint(run)
    refused(capsys, ["report", str(run), "--no-plots"], name)
    assert fingerprint(run) == before


def test_report_reproduces_the_run_and_says_how_it_stopped(earlier_run, tmp_path, capsys):
    run = copy_run(earlier_run, tmp_path / "run")
    original = json.loads((run / "metrics.json").read_text())
    assert original["stopped_by"] is None and original["telemetry_rows"] == 200
    assert main(["report", str(run), "--no-plots"]) == EXIT_OK
    again = json.loads((run / "metrics.json").read_text())
    assert again == original


# -- long runs ------------------------------------------------------------------------------------------
def test_a_run_whose_telemetry_cannot_fit_on_the_disk_is_refused_naming_both_figures(tmp_path, capsys):
    out = tmp_path / "run"
    refused(capsys, ["run", str(EXP), "--out", str(out), "--backend", "sim", "--set", "duration_s=900000",
                     "--no-progress"], "needs up to", "free", "telemetry.decimation")
    assert not (out / "telemetry.csv").exists()


def test_a_large_telemetry_is_announced_and_the_estimate_is_an_upper_bound(earlier_run, tmp_path):
    warning = results.check_disk_space(tmp_path, results.LARGE_TELEMETRY_BYTES + 1, "the telemetry")
    assert warning is not None and "1.0 GB" in warning
    assert results.check_disk_space(tmp_path, 1000, "the telemetry") is None
    with pytest.raises(results.ResultsError, match="free"):
        results.check_disk_space(tmp_path, 10**18, "the telemetry")
    telemetry = earlier_run / "telemetry.csv"
    header = telemetry.read_text().splitlines()[0].split(",")
    assert telemetry.stat().st_size <= results.telemetry_bytes(200, len(header))


# -- the small things -----------------------------------------------------------------------------------
def test_version_names_the_build(capsys):
    assert main(["--version"]) == EXIT_OK
    out = capsys.readouterr().out
    assert out.startswith("teleop ") and ("compiled" in out or "interpreted" in out)


def test_every_option_and_argument_has_plain_help():
    parser = _parser()
    subcommands = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, sub in subcommands.choices.items():
        for action in sub._actions:
            if action.dest == "help":
                continue
            assert action.help, f"teleop {name} {action.option_strings or action.dest}: no help"
            assert "``" not in action.help and ":func:" not in action.help, (name, action.help)
        assert sub.description and "``" not in sub.description, name
    assert "``" not in (parser.description or "")
    run = subcommands.choices["run"]
    out = next(a for a in run._actions if a.dest == "out")
    assert "runs/NAME_sim" in out.help


def test_a_failure_of_the_tool_is_one_line_without_a_traceback(monkeypatch, capsys):
    import teleop.cli as cli

    def broken(args: object) -> int:
        raise RuntimeError("something inside broke")

    args = cli._parser().parse_args(["devices"])
    args.handler = broken
    monkeypatch.setattr(cli, "_parser", lambda: _FixedParser(args))
    monkeypatch.delenv("TELEOP_DEBUG", raising=False)
    code = main(["devices"])
    err = capsys.readouterr().err
    assert code == 1 and "internal error: RuntimeError: something inside broke" in err and "Traceback" not in err


class _FixedParser:
    """A parser whose parse_args returns the namespace it was given (a handler that fails)."""

    def __init__(self, args: object) -> None:
        self.args = args

    def parse_args(self, argv: object) -> object:
        return self.args
