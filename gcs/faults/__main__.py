"""``python -m gcs.faults`` is ``sailplane faults``."""

import sys

from gcs.faults.cli import main

sys.exit(main())
