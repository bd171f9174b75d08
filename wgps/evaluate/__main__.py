import sys

from wgps.evaluate.cli import main

sys.exit(main())
