import os

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from quadlab import Vehicle  # noqa: E402


@pytest.fixture(scope="session")
def thesis_vehicle() -> Vehicle:
    return Vehicle.preset("benigno2015")


@pytest.fixture(scope="session")
def asym_vehicle() -> Vehicle:
    """A vehicle with three different principal moments (Ixx != Iyy != Izz)."""
    return Vehicle.preset("benigno2015").replace(Ixx=7.1e-3, Iyy=9.8e-3, Izz=15.2e-3)


def browser_missing(selenium: bool, binary: str | None, driver: str | None) -> str:
    """What the browser tests lack, as one line that says what to install ('' for nothing)."""
    need = [what for what, have in (("selenium (pip install selenium)", selenium),
                                    ("chromium", binary), ("chromium-driver", driver)) if not have]
    if not need:
        return ""
    return ("the browser tests need " + ", ".join(need)
            + " (on Debian: apt-get install chromium chromium-driver; .ci/run installs them "
            "and sets CI=true, which makes a missing browser a failure, not a skip)")


@pytest.fixture(scope="session")
def browser():
    """Debian's headless Chromium driven by Selenium (the one browser fixture of the suite).

    ``.ci/run`` installs ``chromium`` and ``chromium-driver`` with apt-get; the flags keep
    Chromium off the (closed) network and let it run as root in a container.
    """
    import shutil
    import tempfile

    try:
        from selenium import webdriver
    except ImportError:
        webdriver = None
    binary = shutil.which("chromium") or shutil.which("chromium-browser")
    driver_path = shutil.which("chromedriver")
    missing = browser_missing(webdriver is not None, binary, driver_path)
    if missing:
        # CI keeps running them: there a missing browser is a failure, not a skip
        (pytest.fail if os.environ.get("CI", "").lower() == "true" else pytest.skip)(missing)
    opts = webdriver.ChromeOptions()
    opts.binary_location = binary
    profile = tempfile.mkdtemp(prefix="quadlab-chromium-")
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage",
                 "--window-size=1400,1000", f"--user-data-dir={profile}"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    service = webdriver.ChromeService(executable_path=driver_path)
    drv = webdriver.Chrome(options=opts, service=service)
    drv.set_page_load_timeout(60)
    yield drv
    drv.quit()
    shutil.rmtree(profile, ignore_errors=True)


class PythonPath:
    """A built-in controller seen as a user's controller: its Python ``step`` runs (the
    simulator's Python path), where the controller itself would run compiled. Tests compare
    the two paths bit for bit (``from conftest import PythonPath``).
    """

    def __init__(self, inner):
        self.inner = inner

    def reset(self):
        self.inner.reset()

    def step(self, t, x, reference):
        return self.inner.step(t, x, reference)

    @property
    def attitude_reference(self):
        return getattr(self.inner, "attitude_reference", np.asarray(()))


class PythonPathOmega(PythonPath):
    """:class:`PythonPath` of a controller whose ``step`` takes the measured body rates
    (``omega``), as the simulator passes them to a step with that keyword."""

    def step(self, t, x, reference, omega=None):
        return self.inner.step(t, x, reference, omega=omega)
