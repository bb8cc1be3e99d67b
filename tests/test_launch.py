"""The launcher (fastslam.apps.launch): a service forked from the warm server runs as
`python -m` runs it (its arguments, environment, working directory, output and exit status,
a signal's death included), and a launch the server cannot serve as asked is exec'd."""

import json
import os
import signal
import subprocess
from pathlib import Path

import pytest

from fastslam.apps.launch import ForkedProcess, Launcher

MODULE = "tests.launched_probe"
ROOT = Path(__file__).resolve().parent.parent  # for an exec'd probe run from elsewhere


def launch(launcher, log, *args, env=None):
    env = os.environ | {"PROBE": "here"} if env is None else env
    env = env | {"PYTHONPATH": str(ROOT)}
    return launcher.start([MODULE, *args], log, env)


@pytest.mark.parametrize("status", [0, 3])
def test_forked_and_execd_alike(tmp_path, monkeypatch, status):
    monkeypatch.chdir(tmp_path)
    seen = {}
    for way in ("fork", "exec"):
        log = tmp_path / f"{way}.log"
        proc = launch(Launcher(way), log, "a b", "--x", str(status))
        assert isinstance(proc, ForkedProcess) == (way == "fork")
        assert proc.wait(timeout=60) == status
        assert proc.returncode == proc.poll() == status
        lines = log.read_text().splitlines()
        seen[way] = (json.loads(lines[0]), lines[1:])
    assert seen["fork"] == seen["exec"]
    said = {"argv": ["a b", "--x", str(status)], "cwd": str(tmp_path), "env": "here"}
    assert seen["fork"][0] == said | {"check": os.environ.get("FASTSLAM_WIRE_CHECK") == "1"}
    assert seen["fork"][1] == ["to stderr"]


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGKILL])
def test_a_signal_ends_a_forked_process_as_it_ends_an_execd_one(tmp_path, signum):
    for way in ("fork", "exec"):
        log = tmp_path / f"{way}.log"
        proc = launch(Launcher(way), log, "wait")
        deadline_s = 60.0
        while "to stderr" not in (log.read_text() if log.exists() else ""):
            with pytest.raises(subprocess.TimeoutExpired):
                proc.wait(timeout=0.05)
            deadline_s -= 0.05
            assert deadline_s > 0, f"{way}: the probe did not start"
        assert proc.poll() is None
        proc.send_signal(signum)
        assert proc.wait(timeout=30) == -signum, way


def test_an_import_time_setting_other_than_the_servers_is_taken_up(tmp_path):
    """A child whose FASTSLAM_WIRE_CHECK differs from the fork server's starts afresh, so the
    module that reads it at import reads the launch's value; the same value, no fresh start."""
    launcher = Launcher("fork")
    server = os.environ.get("FASTSLAM_WIRE_CHECK") == "1"
    for check in (not server, server):
        env = os.environ | {"FASTSLAM_WIRE_CHECK": "1" if check else "0"}
        log = tmp_path / f"{check}.log"
        proc = launch(launcher, log, "0", env=env)
        assert isinstance(proc, ForkedProcess)
        assert proc.wait(timeout=60) == 0
        assert json.loads(log.read_text().splitlines()[0])["check"] is check


def test_an_unknown_way_is_refused():
    with pytest.raises(ValueError, match="fork or exec"):
        Launcher("spawn")
