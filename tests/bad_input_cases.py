"""How many generated bad inputs each property-based test tried (printed at the end of the test run by the
``pytest_terminal_summary`` hook in ``conftest.py``). Not a test module."""

from __future__ import annotations

from collections import Counter

CASES: Counter[str] = Counter()  # target -> examples run
ERRORS: Counter[str] = Counter()  # target -> examples that were refused with the one-line error
