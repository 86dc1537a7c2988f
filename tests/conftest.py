"""Make ``tests/support`` importable as ``support`` from every test module; keep signing keys
out of the user's home.

``sailplane up`` / ``run`` create a per-vehicle signing key on first use under
``$SAILPLANE_KEY_DIR`` (:mod:`protocols.signing`): every test process (each xdist worker)
points it at a temporary folder of its own, inherited by the processes the tests start.
"""

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

_KEY_DIR = tempfile.mkdtemp(prefix="sailplane-test-keys-")
os.environ["SAILPLANE_KEY_DIR"] = _KEY_DIR
atexit.register(shutil.rmtree, _KEY_DIR, True)
