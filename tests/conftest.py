import os

os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402

from quadlab import Vehicle  # noqa: E402


@pytest.fixture(scope="session")
def thesis_vehicle() -> Vehicle:
    return Vehicle.preset("benigno2015")


@pytest.fixture(scope="session")
def asym_vehicle() -> Vehicle:
    """A vehicle with three different principal moments (Ixx != Iyy != Izz)."""
    return Vehicle.preset("benigno2015").replace(Ixx=7.1e-3, Iyy=9.8e-3, Izz=15.2e-3)
