"""The command line: every command registered (a missing module is an error), ``analyze`` end to end with its
exit codes (consistent with ``validate``), and the data directory resolution shared with the server."""

from __future__ import annotations

import json

import pytest
from conftest import make_log

from trackscope import cli
from trackscope.config import reset_settings


def test_help_lists_every_command(capsys):
    help_text = cli.build_parser().format_help()
    for name in cli.COMMAND_MODULES:
        assert f"    {name}" in help_text, name
    assert cli.main([]) == 2  # no command: help and a usage exit code
    assert "COMMAND" in capsys.readouterr().out


def test_a_missing_command_module_is_an_error(monkeypatch):
    monkeypatch.setattr(cli, "COMMAND_MODULES", (*cli.COMMAND_MODULES, "no_such_command"))
    with pytest.raises(ModuleNotFoundError, match="no_such_command"):
        cli.build_parser()


@pytest.fixture(scope="module")
def log_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "run.csv"
    path.write_bytes(make_log(40, seed=5))
    return path


def test_analyze_writes_the_profile_csv(log_file, tmp_path, capsys):
    out = tmp_path / "out" / "profile.csv"
    assert cli.main(["analyze", str(log_file), "--out", str(out), "--vehicle", "narrow-gauge-local"]) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "distance_m,speed_kmh,vertical_mm,lateral_mm,vertical_versine_mm,lateral_versine_mm"
    assert len(lines) > 1000  # 40 s at 15 m/s = 600 m on the 0.25 m grid
    assert f"wrote {out}" in capsys.readouterr().out


@pytest.mark.parametrize("vehicle_text,expect", [
    ('{"base": "narrow-gauge-local", "car_body_mass_kg": ', "is not valid JSON"),
    ('{"base": "narrow-gauge-local", "car_body_mass_kg": -5}', "car_body_mass_kg"),
    ('["not", "an", "object"]', "vehicle"),
])
def test_analyze_malformed_vehicle_file_is_one_line_exit_1(log_file, tmp_path, capsys, vehicle_text, expect):
    vehicle = tmp_path / "vehicle.json"
    vehicle.write_text(vehicle_text)
    code = cli.main(["analyze", str(log_file), "--out", str(tmp_path / "p.csv"), "--vehicle", str(vehicle)])
    err = capsys.readouterr().err
    assert code == 1 and err.startswith("rejected: ") and expect in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "p.csv").exists()


def test_analyze_and_validate_agree_on_bad_metadata(log_file, tmp_path, capsys):
    log = tmp_path / "r3.txt"  # a log with another extension: the same sidecar rule for both commands
    log.write_bytes(log_file.read_bytes())
    (tmp_path / "r3.json").write_text(json.dumps({"direction": "sideways"}))
    assert cli.main(["validate", str(log)]) == 1
    assert 'direction \'sideways\' must be "up"' in capsys.readouterr().out
    assert cli.main(["analyze", str(log), "--out", str(tmp_path / "p.csv")]) == 1
    assert 'direction \'sideways\' must be "up"' in capsys.readouterr().err
    (tmp_path / "r3.json").write_text(json.dumps({"direction": "up", "train": "EMU-1"}))
    assert cli.main(["validate", str(log)]) == 0
    assert cli.main(["analyze", str(log), "--out", str(tmp_path / "p.csv"), "--vehicle", "no-such-preset"]) == 1
    assert "unknown vehicle preset 'no-such-preset'" in capsys.readouterr().err


def test_validate_checks_the_metadata_against_a_line_file(log_file, tmp_path, capsys):
    line = tmp_path / "line.json"
    line.write_text(json.dumps({"code": "L1", "stations": [{"code": "A", "chainage_m": 0}, {"code": "B", "chainage_m": 900}]}))
    meta = tmp_path / "m.json"
    meta.write_text(json.dumps({"line": "L1", "direction": "down", "from_station": "A", "to_station": "B"}))
    assert cli.main(["validate", str(log_file), "--metadata", str(meta), "--line", str(line)]) == 1
    assert "contradicts A -> B" in capsys.readouterr().out
    meta.write_text(json.dumps({"line": "L1", "from_station": "A", "to_station": "X"}))
    assert cli.main(["validate", str(log_file), "--metadata", str(meta), "--line", str(line)]) == 1
    assert "'X' is not a station of line 'L1'" in capsys.readouterr().out
    meta.write_text(json.dumps({"line": "L2"}))
    assert cli.main(["validate", str(log_file), "--metadata", str(meta), "--line", str(line)]) == 1
    assert "is not the line of" in capsys.readouterr().out


@pytest.fixture()
def clean_location(monkeypatch, tmp_path):
    """No data dir / database from the environment; the current folder is an empty temporary one."""
    for var in ("TRACKSCOPE_DATA_DIR", "TRACKSCOPE_DATABASE_URL"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("TRACKSCOPE_CONFIG", "")
    monkeypatch.chdir(tmp_path)
    yield tmp_path
    reset_settings()


def test_commands_refuse_to_create_an_empty_database(clean_location, capsys):
    assert cli.main(["user", "list"]) == 1
    err = capsys.readouterr().err
    assert f"no TrackScope database at {clean_location / 'data' / 'trackscope.db'}" in err
    assert "the default ./data of the current folder" in err
    assert not (clean_location / "data").exists()  # nothing was created
    assert cli.main(["apikey", "create", "--name", "x", "--data-dir", str(clean_location / "elsewhere")]) == 1
    assert "(data directory from --data-dir)" in capsys.readouterr().err
    assert not (clean_location / "elsewhere").exists()


def test_config_file_names_the_data_dir_for_every_command(clean_location, monkeypatch, capsys):
    from trackscope.config import service_settings
    from trackscope.db.session import migrate

    conf = clean_location / "etc" / "trackscope.toml"
    conf.parent.mkdir()
    conf.write_text('data_dir = "../srv-data"\nsession_hours = 2\n')
    monkeypatch.setenv("TRACKSCOPE_CONFIG", str(conf))
    settings = service_settings(create=True)  # what `serve` resolves
    assert settings.data_path == clean_location / "srv-data" and settings.session_hours == 2
    migrate(settings.db_url)
    monkeypatch.chdir(clean_location / "etc")  # from any folder, the commands find the same database
    assert cli.main(["user", "create", "alice", "--password", "pw-1234567", "--role", "viewer"]) == 0
    capsys.readouterr()
    assert cli.main(["user", "list"]) == 0
    assert capsys.readouterr().out.startswith("alice\tviewer")
    monkeypatch.setenv("TRACKSCOPE_DATA_DIR", str(clean_location / "other"))  # the environment beats the file
    assert cli.main(["user", "list"]) == 1
    assert "(data directory from TRACKSCOPE_DATA_DIR)" in capsys.readouterr().err
    conf.write_text("data_dir = [1, 2")
    monkeypatch.delenv("TRACKSCOPE_DATA_DIR")
    assert cli.main(["user", "list"]) == 1
    assert f"configuration file {conf}" in capsys.readouterr().err
