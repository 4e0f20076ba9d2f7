"""Issue 18, defects 8 (SIGINT), 9 and 10: Ctrl+C at any moment is exit 130 with ``error: interrupted``; a
project being created by ``--save-project`` is made whole or not at all; two writers of one project do not
corrupt each other (an advisory lock, temporaries unique per process)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from core.io.atomic import atomic_write_text
from tests.reliability.conftest import run_cli

REPO = Path(__file__).resolve().parents[2]
OMNISFM = REPO / ".venv" / "bin" / "omnisfm"
SAMPLE_MATCHES = REPO / "sample_projects" / "fisheye190_room" / "MATCHES.json"


#: the console script's lines (``.venv/bin/omnisfm``), with a line on stdout once ``main`` has begun (its parser
#: is built): the delays count from there, so that they hold on a busy machine. Before ``main``'s first line, a
#: Ctrl+C is the interpreter's (its ``site`` import: "Fatal Python error") or the console script's own few lines;
#: a line printed there and a signal sent on reading it landed in the script (CI, session 12), not in OmniSfM.
CONSOLE_SCRIPT = (
    "import sys\nimport app.cli as cli\nbuild_parser = cli.build_parser\n"
    "def announced():\n    print('up', flush=True)\n    return build_parser()\n"
    "cli.build_parser = announced\nsys.exit(cli.main())\n")


def _interrupted_run(tmp_path, command, delay_s: float) -> tuple[int, str]:
    # the child starts as from a terminal, Ctrl+C at its default action: a test runner started in the background
    # (nohup ... &) ignores SIGINT, and a process that starts with it ignored keeps ignoring it
    child = subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=dict(os.environ, PYTHONPATH=str(REPO)),
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    if command[0] == sys.executable:
        assert child.stdout.readline().strip() == "up"
    time.sleep(delay_s)
    child.send_signal(signal.SIGINT)
    _, err = child.communicate(timeout=300)
    return child.returncode, err


@pytest.mark.parametrize("delay_s", [0.0, 0.1, 0.5, 1.5])
def test_sigint_at_any_moment_is_exit_130(tmp_path, delay_s):
    """From the commands' imports to the estimation and the save."""
    args = ["autocalibrate", "--matches", str(SAMPLE_MATCHES), "--quiet", "--save-project", str(tmp_path / "P")]
    code, err = _interrupted_run(tmp_path, [sys.executable, "-c", CONSOLE_SCRIPT, *args], delay_s)
    assert code == 130, (code, err)
    assert err.strip().splitlines()[-1] == "error: interrupted" and "Traceback" not in err, err
    assert [p.name for p in tmp_path.iterdir()] == []  # no half-made project, no temporary sibling


def test_sigint_to_the_installed_command(tmp_path):
    args = ["autocalibrate", "--matches", str(SAMPLE_MATCHES), "--quiet", "--save-project", str(tmp_path / "P")]
    code, err = _interrupted_run(tmp_path, [str(OMNISFM), *args], 1.0)
    assert code == 130 and err.strip().splitlines()[-1] == "error: interrupted", (code, err)
    assert [p.name for p in tmp_path.iterdir()] == []


def _interrupt_after_the_images(monkeypatch):
    """Ctrl+C in the middle of the project's save: after its images are copied, before project.json."""
    import core.io.project as project_io

    def interrupted(project, folder=None, *args, **kwargs):
        assert any(Path(project.folder).rglob("*.png")), "the images should be copied by now"
        raise KeyboardInterrupt

    monkeypatch.setattr(project_io, "save_project", interrupted)  # the writer of project.json (imported on call)


def test_ctrl_c_during_save_project_leaves_no_half_project(tmp_path, matches_doc, monkeypatch):
    path, _ = matches_doc
    _interrupt_after_the_images(monkeypatch)
    target = tmp_path / "out" / "P"
    target.parent.mkdir()
    run = run_cli("autocalibrate", "--matches", path, "--save-project", target, "--quiet")
    assert run.code == 130 and run.error_line() == "error: interrupted"
    assert list(target.parent.iterdir()) == []
    target.mkdir()  # an empty folder given: it stays empty
    run = run_cli("autocalibrate", "--matches", path, "--save-project", target, "--quiet")
    assert run.code == 130 and list(target.iterdir()) == [] and list(target.parent.iterdir()) == [target]


def test_ctrl_c_during_save_project_into_a_folder_with_files_keeps_only_them(tmp_path, matches_doc, monkeypatch):
    path, _ = matches_doc
    _interrupt_after_the_images(monkeypatch)
    target = tmp_path / "P"
    target.mkdir()
    (target / "notes.txt").write_text("mine")
    run = run_cli("autocalibrate", "--matches", path, "--save-project", target, "--quiet")
    assert run.code == 130
    assert [p.name for p in target.rglob("*")] == ["notes.txt"] and (target / "notes.txt").read_text() == "mine"


def test_a_second_writer_of_a_project_is_refused_naming_the_holder(project, monkeypatch):
    import core.pipeline.multi_view.sequence_project as sequence_project

    holder = subprocess.Popen([sys.executable, "-c", "import sys\nfrom core.io.project import ProjectLock\n"
                               "lock = ProjectLock(sys.argv[1])\nprint('held', flush=True)\nsys.stdin.read()\n",
                               str(project)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                              cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)))
    try:
        assert holder.stdout.readline().strip() == "held"

        def never(*args, **kwargs):
            raise AssertionError("the reconstruction ran while another process held the project")

        monkeypatch.setattr(sequence_project, "reconstruct_project", never)
        before = (project / "project.json").read_bytes()
        run = run_cli("reconstruct", project, "--quiet")
        assert run.code == 2, run.stderr
        line = run.error_line()
        assert str(project) in line and f"pid {holder.pid}" in line
        assert (project / "project.json").read_bytes() == before
    finally:
        holder.stdin.close()
        holder.wait(timeout=60)
    from core.io.project import ProjectLock
    ProjectLock(project).close()  # released with its holder: the next writer may go


def test_temporaries_of_a_running_writer_are_not_removed(tmp_path):
    """A killed writer's temporary is cleaned up by the next write; a running writer's is not (it was, and
    that writer's rename then failed with 'No such file or directory')."""
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        target = tmp_path / "project.json"
        live = tmp_path / f".project.json.{sleeper.pid}-abcd.tmp"
        dead = tmp_path / ".project.json.999999999-efgh.tmp"
        live.write_text("being written")
        dead.write_text("left by a killed write")
        atomic_write_text(target, "{}")
        assert target.read_text() == "{}"
        assert live.exists() and not dead.exists()
    finally:
        sleeper.kill()
        sleeper.wait()


#: a command whose work starts with a Ctrl+C raised inside a callback Python runs on the side (a weakref's, as
#: importlib's module-lock callback while modules load: CI of session 16, the 0.0 s case above, exit 0), then works
#: on for 20 s
SWALLOWED_SCRIPT = (
    "import sys, time, weakref\nimport app.cli as cli\n"
    "class Lock:\n    pass\n"
    "def callback(ref):\n    raise KeyboardInterrupt\n"
    "def work(args):\n    lock = Lock()\n    ref = weakref.ref(lock, callback)\n    del lock\n"
    "    t = time.monotonic()\n    while time.monotonic() - t < 20:\n        pass\n    return 0\n"
    "import app.commands.autocalibrate as command\ncommand.run = work\nsys.exit(cli.main())\n")


def test_a_ctrl_c_python_would_ignore_in_a_callback_still_ends_the_command(tmp_path):
    args = ["autocalibrate", "--matches", str(SAMPLE_MATCHES), "--quiet"]
    child = subprocess.run([sys.executable, "-c", SWALLOWED_SCRIPT, *args], cwd=tmp_path, capture_output=True,
                           text=True, timeout=120, env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert child.returncode == 130, (child.returncode, child.stderr)
    assert child.stderr.strip().splitlines()[-1] == "error: interrupted", child.stderr
    assert "Exception ignored" not in child.stderr, child.stderr
