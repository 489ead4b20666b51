"""Fixtures for the network tests."""

from __future__ import annotations

import pytest

from tests.modules.helpers import TINY_CONFIGS


@pytest.fixture(params=sorted(TINY_CONFIGS))
def tiny_config(request):
    """Each model family at a tiny size."""
    return TINY_CONFIGS[request.param]
