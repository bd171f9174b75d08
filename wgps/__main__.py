"""``python -m wgps <command>``: the same as ``wgps <command>``."""

import sys

from wgps.cli import main

sys.exit(main())
