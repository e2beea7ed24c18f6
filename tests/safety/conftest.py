from __future__ import annotations

import pytest

from calibration.file import default_calibration


@pytest.fixture
def calibration():
    return default_calibration()
