"""`python -m fastslam` is the `fastslam` command."""

import sys

from fastslam.apps.cli import main

sys.exit(main())
