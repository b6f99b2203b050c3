"""The ``pilco-casadi`` command ends every expected error with one line naming the file or key and exit status 2
(``check``: 1 for an unstable closed loop), and keeps the traceback of a real bug."""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import tempfile
import traceback
from pathlib import Path

import casadi as ca
import pytest

import pilco_casadi.analysis.check as check_module
from pilco_casadi import cli
from pilco_casadi.cli import main
from pilco_casadi.errors import InvalidArgumentError
from pilco_casadi.learning import LearnSettings, learn
from pilco_casadi.learning.scenarios import get_scenario
from pilco_casadi.learning.search import PolicySearchSettings

NOBODY = 65534


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A small pendulum run folder (two 2 s trials)."""
    out = tmp_path_factory.mktemp("cli") / "run"
    sc = get_scenario("pendulum").replace(centres=5, duration_s=2.0, random_trials=1)
    learn(sc, LearnSettings(seed=3, trials=1, search=PolicySearchSettings(max_iter=5)), out, log=None)
    return out


def one_line(err: str, start: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(start) and "Traceback" not in err, err
    return lines[0]


@contextlib.contextmanager
def read_only_copy(run: Path):
    """A copy of the run folder that the unprivileged user of :func:`unprivileged` can read but not write."""
    base = Path(tempfile.mkdtemp(prefix="pilco-read-only-"))
    try:
        base.chmod(0o755)
        ro = base / "run"
        shutil.copytree(run, ro)
        for p in ro.iterdir():
            p.chmod(0o444)
        ro.chmod(0o555)
        base.chmod(0o555)
        yield ro
    finally:
        base.chmod(0o755)
        (base / "run").chmod(0o755)
        shutil.rmtree(base)


def unprivileged(argv: list[str]) -> tuple[object, str, str]:
    """``main(argv)`` in a forked child without the privileges to write into read-only folders (as root:
    as user nobody, since root writes anywhere); returns (exit status or the traceback, stdout, stderr)."""
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: report and leave without running any parent cleanup
        os.close(read_end)
        try:
            if os.geteuid() == 0:
                os.setgroups([])
                os.setgid(NOBODY)
                os.setuid(NOBODY)
            out, err = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    status: object = main(argv)
                except BaseException:  # noqa: BLE001 - a traceback is what the test must see
                    status = "raised: " + traceback.format_exc()
            payload = {"status": status, "out": out.getvalue(), "err": err.getvalue()}
        except BaseException:  # noqa: BLE001
            payload = {"status": "child failed: " + traceback.format_exc(), "out": "", "err": ""}
        with os.fdopen(write_end, "wb") as fh:
            fh.write(json.dumps(payload).encode())
        os._exit(0)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as fh:
        payload = json.loads(fh.read())
    os.waitpid(pid, 0)
    return payload["status"], payload["out"], payload["err"]


def test_learn_into_a_file_or_resuming_a_file_is_one_line(tmp_path, capsys):
    # before: FileExistsError tracebacks
    f = tmp_path / "notes.txt"
    f.write_text("x")
    assert main(["learn", "pendulum", "--out", str(f)]) == 2
    assert f"--out: {f} is a file, expected a run folder" in one_line(capsys.readouterr().err, "pilco-casadi learn: ")
    for argv in (["learn", "pendulum", "--resume", str(f)], ["learn", "--resume", str(f)]):
        assert main(argv) == 2
        assert f"--resume: {f} is a file" in one_line(capsys.readouterr().err, "pilco-casadi learn: ")
    assert main(["learn", "pendulum", "--out", str(f / "run")]) == 2  # a file on the way
    assert f"{f} is a file" in one_line(capsys.readouterr().err, "pilco-casadi learn: ")
    assert f.read_text() == "x"


def test_learn_into_a_read_only_place_is_one_line(run):
    with read_only_copy(run) as ro:
        status, _, err = unprivileged(["learn", "pendulum", "--out", str(ro / "new")])
        assert status == 2, status
        assert f"cannot write into {ro}" in one_line(err, "pilco-casadi learn: ")
        status, _, err = unprivileged(["learn", "--resume", str(ro)])  # a finished run, its folder read-only
        assert status == 2, status
        assert f"cannot write into {ro}" in one_line(err, "pilco-casadi learn: ")


def test_export_and_check_of_a_read_only_run_folder_end_without_a_traceback(run):
    # before: PermissionError tracebacks (exit status 1 for check, as for an unstable loop)
    with read_only_copy(run) as ro:
        status, _, err = unprivileged(["export", str(ro)])
        assert status == 2, status
        assert f"{ro}: cannot write the exported files into this folder" in one_line(err, "pilco-casadi export: ")
        status, out, err = unprivileged(["check", str(ro), "--no-roa"])
        assert status in (0, 1), status  # the check ran: its status is the closed loop's
        assert "closed-loop poles" in out
        assert "poles.png: Permission denied" in one_line(err, "warning: poles plot not written: ")


def test_check_exits_2_when_it_cannot_read_and_1_when_the_loop_is_unstable(run, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(run, out)
    # a policy doing nothing leaves the upright pendulum unstable: status 1
    from pilco_casadi._util.files import Manifest, stage_bytes
    from pilco_casadi.learning.runfolder import policy_bytes

    x = ca.SX.sym("x", 2)
    zero = ca.Function("policy", [x], [0 * x[0]], ["x"], ["u"])
    Manifest.open(out).commit([stage_bytes(out / "policy.casadi", policy_bytes(zero))])
    assert main(["check", str(out), "--no-roa"]) == 1
    assert "NOT STABLE" in capsys.readouterr().out
    with read_only_copy(run) as ro:  # cannot read: 2
        ro.parent.chmod(0o755)
        ro.chmod(0o000)  # nobody may enter (root may: the check runs unprivileged)
        status, _, err = unprivileged(["check", str(ro), "--no-roa"])
    assert status == 2, status
    assert "Permission denied" in one_line(err, "pilco-casadi check: ")
    (out / "policy.casadi").unlink()
    assert main(["check", str(out), "--no-roa"]) == 2
    assert "no policy file" in one_line(capsys.readouterr().err, "pilco-casadi check: ")


def test_every_error_of_the_package_is_one_line_and_a_bug_keeps_its_traceback(run, monkeypatch, capsys):
    def raising(exc):
        def check_run(*args, **kw):
            raise exc
        return check_run

    monkeypatch.setattr(check_module, "check_run", raising(InvalidArgumentError("first: part\n  second part")))
    assert main(["check", str(run)]) == 2
    assert one_line(capsys.readouterr().err, "pilco-casadi check: ") == "pilco-casadi check: first: part; second part"
    monkeypatch.setattr(check_module, "check_run", raising(PermissionError(13, "Permission denied", "/x/y.json")))
    assert main(["check", str(run)]) == 2
    assert one_line(capsys.readouterr().err, "") == "pilco-casadi check: /x/y.json: Permission denied"
    monkeypatch.setattr(check_module, "check_run", raising(ZeroDivisionError("a bug")))
    with pytest.raises(ZeroDivisionError, match="a bug"):
        main(["check", str(run)])
    monkeypatch.setattr(check_module, "check_run", raising(KeyboardInterrupt()))
    assert main(["check", str(run)]) == cli.INTERRUPTED == 130
    assert one_line(capsys.readouterr().err, "") == "pilco-casadi check: interrupted"


def test_a_toml_syntax_error_is_one_line_naming_the_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    assert main(["learn", str(bad), "--out", str(tmp_path / "run")]) == 2
    assert f"{bad}: not a valid TOML file" in one_line(capsys.readouterr().err, "pilco-casadi learn: ")
    assert not (tmp_path / "run").exists()


def test_the_learn_command_takes_the_scenarios_start_spread_unless_told_otherwise():
    from pilco_casadi.cli import _learn_settings, build_parser

    def scenario(*args):
        return _learn_settings(build_parser().parse_args(["learn", *args]))[0]

    assert (scenario("cartpole").start_spread, scenario("pendulum").start_spread) == (2.0, 1.0)
    assert scenario("cartpole", "--start-spread", "1").start_spread == 1.0
    with pytest.raises(ValueError, match="start_spread"):
        scenario("pendulum", "--start-spread", "0")


def test_the_learn_command_takes_the_scenarios_horizon_curriculum_unless_told_otherwise():
    from pilco_casadi.cli import _learn_settings, build_parser

    def scenario(*args):
        return _learn_settings(build_parser().parse_args(["learn", *args]))[0]

    assert scenario("double-pendulum").horizon_start_s is None  # none: the scenario's horizon throughout
    assert scenario("double-pendulum", "--horizon-start", "1.5").horizon_start_s == 1.5
    assert scenario("double-pendulum", "--horizon-start", "1.5", "--horizon-start", "off").horizon_start_s is None
    with pytest.raises(ValueError, match="horizon_start_s"):
        scenario("double-pendulum", "--horizon-start", "0")
    with pytest.raises(SystemExit):
        scenario("double-pendulum", "--horizon-start", "soon")
    with pytest.raises(ValueError, match="--horizon-start"):  # a resumed run keeps the curriculum it had
        scenario("--resume", "somewhere", "--horizon-start", "1.5")


def test_the_learn_command_limits_the_competing_searches_a_stuck_policy_may_win():
    from pilco_casadi.cli import _learn_settings, build_parser

    def settings(*args):
        return _learn_settings(build_parser().parse_args(["learn", "pendulum", *args]))[1]

    assert settings().stall.compete_limit == 0
    assert settings("--compete-limit", "3").stall.compete_limit == 3
    with pytest.raises(InvalidArgumentError, match=r"^--compete-limit -1: stall\.compete_limit: expected 0"):
        settings("--compete-limit", "-1")
