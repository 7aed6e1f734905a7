"""Shared fixtures and the tolerance table of the test suite."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

#: Named tolerances (see the test that uses each).
TOL = {
    "symbolic_vs_hand": 1e-12,  # CasADi derivation vs hand derivation, relative
    "fd_rel": 1e-6,  # central finite differences, relative
    "error_dynamics": 1e-7,  # closed loop of the controller model vs linear error ODE, abs
    "rk4_vs_cvodes_varpi": 1e-3,  # rad/s, Gait 1, 20 s, dt = 0.01
    "rk4_vs_cvodes_rot": 1e-5,  # rotation-matrix entries
    "rk4_vs_cvodes_z": 1e-5,  # m
}


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture
def tol() -> dict[str, float]:
    """The named tolerance table, as a fixture (test modules do not import each other)."""
    return TOL


@pytest.fixture(scope="session")
def reproduced_quick(tmp_path_factory):
    """One ``tiltcas reproduce --quick --no-progress`` run shared by the report and verdict tests."""
    from tiltcas.cli import main

    out = tmp_path_factory.mktemp("reproduce")
    assert main(["reproduce", "--quick", "--no-progress", "--out", str(out)]) == 0
    return out


# ------------------------------------------------------------------ a real headless browser
_BROWSER_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--hide-scrollbars",
    "--enable-logging=stderr",
    "--v=0",
)


def _chromium() -> str | None:
    import shutil

    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        if path := shutil.which(name):
            return path
    return None


@pytest.fixture
def browser_check():
    """``check(page, tmp_path) -> (console_messages, grey_level_std)`` in headless Chromium.

    Skips where no Chromium/Chrome is installed (CI may have none). The screenshot is
    ``tmp_path / (page.stem + ".screenshot.png")``.
    """
    import os
    import subprocess

    browser = _chromium()
    if browser is None:
        pytest.skip("no Chromium/Chrome installed")

    def check(page, tmp_path):
        png = tmp_path / (page.stem + ".screenshot.png")
        proc = subprocess.run(
            [
                browser,
                *_BROWSER_FLAGS,
                f"--user-data-dir={tmp_path / 'chromium-profile'}",
                "--window-size=1280,1600",
                f"--screenshot={png}",
                page.resolve().as_uri(),
            ],
            capture_output=True,
            text=True,
            timeout=180,
            env={**os.environ, "HOME": str(tmp_path)},
        )
        assert png.is_file(), proc.stderr[-2000:]
        # Headless Chromium logs every console message as INFO:CONSOLE (no level); the
        # report runs no script, so any console message is an error.
        errors = [line for line in proc.stderr.splitlines() if ":CONSOLE" in line]
        grey = plt.imread(png)[..., :3].mean(axis=-1)
        return errors, float(grey.std())

    return check
