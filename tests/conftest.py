"""Root conftest: makes the suite's shared helpers (``tests/testkit.py``) importable everywhere.

The helpers live in ``testkit`` rather than here because ``from conftest import ...`` is not
reliable: the conftests below (``tests/agent/conftest.py``) are also modules named ``conftest``
and pytest swaps ``sys.modules["conftest"]`` as it loads each one. pytest's default "prepend"
import mode already puts this folder on ``sys.path`` when it loads this file; the insert below
keeps ``import testkit`` working under any import mode.
"""

from __future__ import annotations

import sys
from pathlib import Path

_HERE = str(Path(__file__).resolve().parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)
