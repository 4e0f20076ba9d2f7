"""The ``omnisfm`` console script: version, usage errors, exit codes, JSON input/output helpers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import types
from pathlib import Path

import pytest

from app import cli
from app.cli_io import check_not_input, read_json_input, write_json_output
from core.errors import EstimationError, InputError

REPO = Path(__file__).resolve().parents[1]
OMNISFM = REPO / ".venv" / "bin" / "omnisfm"


def run(*args, script=None):
    cmd = [str(OMNISFM), *args] if script is None else [*script, *args]
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=REPO, env=env)


def test_version():
    out = run("--version")
    assert out.returncode == 0 and out.stdout.strip() == "omnisfm 0.1.0"


@pytest.mark.parametrize("args", [("--frobnicate",), ("gui", "--frobnicate"), ("nosuchcommand",), ()])
def test_usage_errors_are_one_line_exit_2(args):
    out = run(*args)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in out.stderr


def test_gui_on_missing_folder(tmp_path):
    out = run("gui", str(tmp_path / "nope"))
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [f"error: {tmp_path / 'nope'}: project folder not found"]


def test_gui_on_broken_project_names_the_field(tmp_path):
    (tmp_path / "project.json").write_text('{"format_version": 1, "name": "x", "images": 3}')
    out = run("gui", str(tmp_path))
    assert out.returncode == 2
    assert out.stderr.strip() == "error: project.json: images: must be a list, got 3"


def test_python_m_app_is_gui(tmp_path):
    out = run(str(tmp_path / "nope"), script=[sys.executable, "-m", "app"])
    assert out.returncode == 2 and "project folder not found" in out.stderr


def _fake_command(exc):
    def register(subparsers):
        p = subparsers.add_parser("boom")
        p.set_defaults(func=lambda args: (_ for _ in ()).throw(exc))
    return types.SimpleNamespace(__name__="app.commands.boom", register=register)


@pytest.mark.parametrize("exc, code, line", [
    (InputError("matches.json: matches: too few (3)"), 2, "error: matches.json: matches: too few (3)"),
    (EstimationError("no model with enough inliers"), 3, "error: no model with enough inliers"),
    (KeyboardInterrupt(), 130, "error: interrupted"),
])
def test_exit_codes(monkeypatch, capsys, exc, code, line):
    monkeypatch.setattr(cli, "COMMANDS", [*cli.COMMANDS, _fake_command(exc)])
    assert cli.main(["boom"]) == code
    assert capsys.readouterr().err.strip().splitlines() == [line]


def test_read_json_input(tmp_path):
    good = tmp_path / "m.json"
    good.write_text('{"matches": [[1, 2.5, 3, 4]]}')
    assert read_json_input(good, "matches") == {"matches": [[1, 2.5, 3, 4]]}
    for text, needle in [('{"a": NaN}', "NaN is not allowed"), ('{"a": -Infinity}', "-Infinity"),
                         ('{"a": 1e400}', "out of range"), ('{"a": [1, 2', "not valid JSON")]:
        good.write_text(text)
        with pytest.raises(InputError, match=needle) as info:
            read_json_input(good, "matches")
        assert str(info.value).startswith(f"matches file {good}: ")
    with pytest.raises(InputError, match=r"matches file .*missing\.json: not found"):
        read_json_input(tmp_path / "missing.json", "matches")
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(InputError, match="cannot be read"):
        read_json_input(tmp_path / "bin.json", "matches")


def test_write_json_output(tmp_path):
    inp = tmp_path / "in.json"
    inp.write_text('{"x": 1}')
    with pytest.raises(InputError, match="refusing to overwrite the input file"):
        write_json_output(tmp_path / "." / "in.json", {"y": 2}, inputs=[inp])
    os.link(inp, tmp_path / "hard.json")
    with pytest.raises(InputError, match="refusing to overwrite"):
        check_not_input(tmp_path / "hard.json", [inp])
    assert json.loads(inp.read_text()) == {"x": 1}
    out = tmp_path / "out.json"
    write_json_output(out, {"y": [1.5, 2]}, inputs=[inp, None])
    assert json.loads(out.read_text()) == {"y": [1.5, 2]}
    with pytest.raises(EstimationError, match="non-finite"):
        write_json_output(tmp_path / "nan.json", {"y": float("nan")})
    assert not (tmp_path / "nan.json").exists()  # complete or absent
    with pytest.raises(InputError, match="does not exist"):
        write_json_output(tmp_path / "no" / "dir.json", {})
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []
