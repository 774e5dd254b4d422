"""Test-wide settings: offline Drake, headless matplotlib, deterministic torch."""

import os

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "none")
os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))


@pytest.fixture
def rng():
    return np.random.default_rng(0)
