"""`python -m fastslam` is the `fastslam` command."""

import sys

from fastslam.cli import main

sys.exit(main())
