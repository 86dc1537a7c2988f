"""``python -m gcs.sequence``: ``sailplane run``."""

import sys

from gcs.sequence.cli import main

sys.exit(main())
