"""The library every service shares (see the README's layout table).

Importing it points numba's on-disk cache at ``<repo>/.cache/numba`` unless ``NUMBA_CACHE_DIR``
says otherwise, so every entry point (``ares``, ``python -m services.*``, tests, benchmarks,
the Docker image's build step) compiles each kernel once per machine and shares the result.
Numba reads the variable when it is first imported, which is always after this package is.
"""

import os
from pathlib import Path

NUMBA_CACHE_DIR = Path(os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".cache" / "numba")))
