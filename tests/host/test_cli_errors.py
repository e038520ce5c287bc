"""A user mistake on the command line is one line and a non-zero exit, never a traceback."""

from __future__ import annotations

import argparse

import pytest

from host.cli import build_parser, main


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["run", "--port", "x", "--target", "P4", "--imu", "sim:h:1", "--hold", "nan"],
            "--hold: 'nan'",
        ),
        (
            ["run", "--port", "x", "--target", "P4", "--imu", "sim:h:1", "--settle", "-5"],
            "--settle: '-5'",
        ),
        (
            ["run", "--port", "x", "--target", "P4", "--imu", "sim:h:1", "--settle", "inf"],
            "--settle: 'inf'",
        ),
        (["demo", "--hold", "-1"], "--hold: '-1'"),
        (["workspace", "--samples", "0"], "--samples: '0': expected 3 to 101"),
        (["workspace", "--samples", "100000000"], "--samples"),
        (["angles", "--imu", "replay:a,b", "--out", "x", "--rate", "1e9"], "--rate: '1e9'"),
        (["trajectory", "P5", "--rate", "0"], "--rate: '0'"),
    ],
)
def test_out_of_range_options_are_refused_by_name(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["trajectory", "P5", "--duration", "1e308"], "at most 60"),
        (["trajectory", "P5", "--max-wrist-speed-mm-s", "1e-300"], "longer than the 60 s"),
        (["demo", "--targets", ","], "name at least one target"),
    ],
)
def test_impossible_values_are_one_line(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # demo's default --log is ./runs
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not any(tmp_path.iterdir())  # a refused command leaves no folder behind


def test_a_rig_file_that_is_not_text_is_one_line(tmp_path, capsys):
    rig = tmp_path / "rig.toml"
    rig.write_bytes(b"\xff\xfe[rig]\n")
    assert main(["points", "--rig", str(rig)]) == 2
    err = capsys.readouterr().err
    assert "not a UTF-8 text file" in err and err.count("\n") == 1


@pytest.mark.parametrize("where", ["folder", "missing"])
def test_emulate_with_an_unusable_trace_is_one_line(tmp_path, capsys, where):
    trace = tmp_path if where == "folder" else tmp_path / "nowhere" / "t.csv"
    assert main(["emulate", "--blank", "--trace", str(trace)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --trace") and err.count("\n") == 1


def test_demo_with_an_unusable_log_folder_is_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["demo", "--log", str(blocker / "sub"), "--targets", "P4"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --log") and err.count("\n") == 1


def test_an_unknown_option_is_reported_by_its_own_command(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["campaign", "--out", "x", "--bogus"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: ") and " campaign " in err.splitlines()[0]
    assert "unrecognized arguments: --bogus" in err


def test_a_missing_third_party_module_is_one_line(monkeypatch, capsys):
    import host.cli as cli

    def missing(*args, **kwargs):
        raise ModuleNotFoundError("No module named 'serial'", name="serial")

    monkeypatch.setattr(cli, "build_parser", missing)
    assert main(["status"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'serial' is not installed" in err and "make setup" in err


def test_flash_mpy_without_mpy_cross_is_one_line(monkeypatch, tmp_path):
    import importlib.util

    from host.errors import UserError
    from host.link import flash

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "mpy_cross" else real(n, *a)
    )
    with pytest.raises(UserError, match="pip install mpy-cross"):
        flash.flash_files(True, tmp_path)


def test_the_command_table_is_what_each_module_registers():
    import argparse
    import importlib

    from host.cli import COMMANDS

    for module, names in COMMANDS.items():
        sub = argparse.ArgumentParser().add_subparsers()
        importlib.import_module(module).register(sub)
        assert tuple(sub.choices) == names, module


def test_one_command_imports_only_its_own_module():
    import ast
    import subprocess
    import sys

    code = (
        "import sys; from host.cli import build_parser; "
        "build_parser(['emulate', '--trace', 'x.csv'], every=False); "
        "print(sorted(m for m in sys.modules if m.startswith('host.cli.')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "['host.cli.emulate']"
    code = code.replace("['emulate', '--trace', 'x.csv']", "['--help']")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    from host.cli import COMMANDS

    assert set(COMMANDS) <= set(ast.literal_eval(out.stdout))  # help lists every command


def _every_parser(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield name, sub
                yield from ((f"{name} {n}", p) for n, p in _every_parser(sub))


def test_every_help_text_renders_as_written():
    # an unescaped % in a help string makes argparse print its own internals instead
    parser = build_parser()
    seen = 0
    for name, sub in _every_parser(parser):
        text = sub.format_help()
        assert "option_strings" not in text and "%(" not in text, name
        seen += 1
    assert seen > 20  # every command and the nested groups (sysid record|fit)
