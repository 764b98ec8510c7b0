from __future__ import annotations

import pytest

from smad.config import Config, load_config


@pytest.fixture
def cfg() -> Config:
    return load_config()
