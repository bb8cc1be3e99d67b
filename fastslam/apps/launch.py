"""Starting the services as processes: `python -m MODULE ARGS`, or the same module run in a
process forked from a warm server.

A service's process spends about 2.5 s of CPU before it serves (numpy, numba and Zenoh
imported, every compiled kernel loaded from the cache: `fastslam.core.warmup`), which is
most of what a short demo, a study's clouds or an integration test spend. The `fork` way
pays it once per launching process: a multiprocessing fork server (Python's `forkserver`
start method) imports the services and loads the kernels (`fastslam.apps.launch_preload`),
then forks one child per service, which starts with all of it in memory (about 0.05 s).
The fork server is single-purpose and opens no Zenoh session, so each child opens its own
as a fresh process would. A child runs the module as `python -m` does (`runpy`, the same
`__main__`, its arguments in `sys.argv`, its output in its log), with the environment and
working directory of the launch, and ends with its exit status; what differs from `python -m`
is only how the process began. Its parent is the fork server, not the launcher: it is
reaped there and its status comes back through multiprocessing.

As with every multiprocessing start method but `fork`, each child first imports the launching
program's main module (as `__mp_main__`): a script that launches services must keep its work
under `if __name__ == "__main__":`, as every entry point here does.

The `exec` way (`FASTSLAM_LAUNCH=exec`, or a command line wrapped to run elsewhere, e.g. in
another host) starts `python -m` with subprocess as before. A forked child whose environment
differs from the fork server's in a variable read at import (`IMPORT_TIME_ENV`) execs
`python -m` itself, since the modules in its memory were imported with the server's value.
"""

from __future__ import annotations

import atexit
import faulthandler
import io
import multiprocessing
import os
import runpy
import signal
import subprocess
import sys
from pathlib import Path

# Read by the project's modules when they are imported (fastslam.net.wire): a child forked
# from the server has the server's values, so a launch with other values is exec'd.
IMPORT_TIME_ENV = ("FASTSLAM_WIRE_CHECK",)
PRELOAD = "fastslam.apps.launch_preload"


class ForkedProcess:
    """A forked service, with the part of subprocess.Popen's interface the launchers use."""

    def __init__(self, process: multiprocessing.process.BaseProcess, args: list[str]) -> None:
        self._process = process
        self.args = args
        self.pid = process.pid

    @property
    def returncode(self) -> int | None:
        return self._process.exitcode

    def poll(self) -> int | None:
        return self._process.exitcode

    def wait(self, timeout: float | None = None) -> int:
        self._process.join(timeout)
        if self._process.exitcode is None:
            raise subprocess.TimeoutExpired(self.args, timeout)
        return self._process.exitcode

    def send_signal(self, signum: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, signum)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _writer(fd: int) -> io.TextIOWrapper:
    return io.TextIOWrapper(io.FileIO(fd, "w", closefd=False), write_through=True)


def _run_module(module: str, args: list[str], log: str | None, env: dict, cwd: str) -> None:
    """The child: `python -m module args` with stdout and stderr in `log` (None: nowhere)."""
    fd = os.open(log or os.devnull, os.O_WRONLY | os.O_APPEND)  # made by the launcher
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    if any(os.environ.get(k) != env.get(k) for k in IMPORT_TIME_ENV):
        # The modules in memory were imported with the server's values: start afresh.
        os.execve(sys.executable, [sys.executable, "-m", module, *args], env)
    sys.stdout, sys.stderr = _writer(1), _writer(2)
    multiprocessing.current_process().name = "MainProcess"  # in its logs, as when exec'd
    os.environ.clear()
    os.environ.update(env)
    os.chdir(cwd)
    if env.get("PYTHONFAULTHANDLER"):
        faulthandler.enable(sys.stderr, all_threads=True)
    sys.argv = [module, *args]
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    finally:
        # What an interpreter's exit runs (a Rerun recording's flush, logging's); the
        # multiprocessing child ends with os._exit, which would skip it.
        atexit._run_exitfuncs()


class Launcher:
    """Starts `python -m MODULE ARGS` processes (module docstring): forked from the warm
    server unless `exec` is asked for (`way`, default from FASTSLAM_LAUNCH: fork or exec)."""

    def __init__(self, way: str | None = None) -> None:
        way = way or os.environ.get("FASTSLAM_LAUNCH", "fork")
        if way not in ("fork", "exec"):
            raise ValueError(f"FASTSLAM_LAUNCH must be fork or exec, got {way!r}")
        self.way = way
        self._context = None

    def _forks(self) -> multiprocessing.context.BaseContext:
        if self._context is None:
            context = multiprocessing.get_context("forkserver")
            context.set_forkserver_preload([PRELOAD])
            self._context = context
        return self._context

    def ready(self) -> None:
        """Have the compiled kernels ready for the processes to come, now rather than at the
        first launch: the fork server started (it imports the services and loads the
        kernels, compiling them the first time), or, exec'ing, the kernels compiled here
        once so that the processes load them from the cache."""
        if self.way == "fork":
            self._forks()
            from multiprocessing import forkserver

            forkserver.ensure_running()
        else:
            from fastslam.core.warmup import warm_up

            warm_up()

    def start(
        self, args: list[str], log: Path | None, env: dict[str, str], wrap=None
    ) -> subprocess.Popen | ForkedProcess:
        """`python -m args...` with stdout and stderr in `log` (None: discarded) and the
        environment `env`; `wrap` (a function of the command line) runs it elsewhere."""
        args = [str(a) for a in args]
        argv = [sys.executable, "-m", *args]
        if self.way == "fork" and wrap is None:
            if log is not None:
                open(log, "w").close()  # there (and empty) on return, as with exec
            process = self._forks().Process(
                target=_run_module,
                args=(args[0], args[1:], None if log is None else str(log), env, os.getcwd()),
                name=args[0],
                daemon=True,  # a launcher that exits normally first stops it (SIGTERM)
            )
            process.start()
            return ForkedProcess(process, argv)
        out = open(log, "w") if log is not None else subprocess.DEVNULL  # noqa: SIM115
        try:
            return subprocess.Popen(
                argv if wrap is None else wrap(argv),
                stdout=out,
                stderr=subprocess.STDOUT,
                env=env,
            )
        finally:
            if log is not None:
                out.close()
