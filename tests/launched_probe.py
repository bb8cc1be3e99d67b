"""A module for tests/test_launch.py to launch: it says what it was started with, then exits
with the status its last argument names (or, given "wait", waits for a signal)."""

import json
import os
import signal
import sys

if __name__ == "__main__":
    from fastslam.net import wire  # its CHECK_ENCODED is read from the environment at import

    said = {"argv": sys.argv[1:], "cwd": os.getcwd(), "env": os.environ.get("PROBE")}
    print(json.dumps(said | {"check": wire.CHECK_ENCODED}))
    print("to stderr", file=sys.stderr)
    if sys.argv[-1] == "wait":
        signal.pause()
    sys.exit(int(sys.argv[-1]))
