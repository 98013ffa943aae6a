"""Session-wide test settings.

Generated artefacts (seeded YOLO weights, ONNX exports) go to THE cache (``ldvrl_runtime.paths.cache_dir()``);
tests point it at a fresh temporary folder so that they never read a stale file from, or write ~250 MB into,
the user's ``~/.cache/ldvrl-bench``.
"""

from __future__ import annotations

import os
import tempfile

os.environ["LDVRL_CACHE_DIR"] = tempfile.mkdtemp(prefix="ldvrl-test-cache-")
