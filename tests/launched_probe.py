"""A module for tests/test_launch.py to launch: it says what it was started with, then exits
with the status its last argument names (or, given "wait", waits for a signal)."""

import json
import os
import signal
import sys

if __name__ == "__main__":
    print(json.dumps({"argv": sys.argv[1:], "cwd": os.getcwd(), "env": os.environ.get("PROBE")}))
    print("to stderr", file=sys.stderr)
    if sys.argv[-1] == "wait":
        signal.pause()
    sys.exit(int(sys.argv[-1]))
