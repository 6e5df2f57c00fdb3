"""Shared test fixtures: where the real public logs are (../shared/data/real beside the checkout)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def real_data_dir() -> Path:
    """$QLOG_REAL_DATA, else ../shared/data/real beside the repository."""
    env = os.environ.get("QLOG_REAL_DATA")
    return Path(env) if env else ROOT.parent / "shared" / "data" / "real"


REAL = real_data_dir()


def real_file(rel: str) -> Path:
    """Path of a real log; skips the calling test with a reason if it is absent."""
    p = REAL / rel
    if not p.exists():
        pytest.skip(f"real log {rel} not present under {REAL}")
    return p


@pytest.fixture
def real():
    """Fixture form of :func:`real_file`."""
    return real_file


# Every property test is derandomized: the README's test command gives the same examples on every run
# (issue 12). Failures found once stay found because the examples do not change.
from hypothesis import settings as _hyp_settings  # noqa: E402

_hyp_settings.register_profile("qlog", derandomize=True, database=None, print_blob=True)
_hyp_settings.load_profile("qlog")
