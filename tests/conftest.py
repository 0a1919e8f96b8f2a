import os
import tempfile

import numpy as np
import pytest
from hypothesis import settings

# CI runs the property tests on a fixed sequence of examples (reproducible); a
# developer's run draws new ones each time.
settings.register_profile("ci", derandomize=True, deadline=None)
if os.environ.get("CI"):
    settings.load_profile("ci")

# Compiled kernels go to a per-session cache unless the user set one.
os.environ.setdefault("SMC_TUNE_CACHE", os.path.join(tempfile.gettempdir(), "smc_tune_test_kernels"))
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
