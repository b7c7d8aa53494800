"""Fixtures shared by the test modules (pytest finds this file; nothing imports it).

Helpers that tests call directly are plain modules under ``tests/helpers/`` (imported as
``tests.helpers.<module>``: ``tests`` is a namespace package on the rootdir, which pyproject's
``pythonpath = ["."]`` puts on ``sys.path``).
"""

import pytest

from sim.rtl.cache import REPO


@pytest.fixture(scope="session")
def build_root():
    """``build/tests/``: the RTL tests' build caches, kept between sessions.

    Builds in it are named by :func:`sim.rtl.cache.content_key` and locked, so parallel workers
    and later sessions share them (a Verilator build costs 30-150 s; a rebuild only follows a
    change of what the key covers).
    """
    root = REPO / "build" / "tests"
    root.mkdir(parents=True, exist_ok=True)
    return root
