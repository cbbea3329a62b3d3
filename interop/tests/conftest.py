"""Shared fixtures: the `uwnav` and `uwnav-eval` binaries and one simulated run with its
`run.mcap`."""

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def uwnav() -> Path:
    """The binary `cargo xtask test` built (UWNAV_BIN), or the debug build beside the clone."""
    path = Path(os.environ.get("UWNAV_BIN", ROOT / "target" / "debug" / "uwnav"))
    if not path.is_file():
        if os.environ.get("CI"):
            pytest.fail(f"{path} is missing: cargo build -p uw-cli --bin uwnav")
        pytest.skip(f"{path} is missing: cargo build -p uw-cli --bin uwnav")
    return path


@pytest.fixture(scope="session")
def uwnav_eval() -> Path:
    """The `uwnav-eval` binary `cargo xtask test` built (UWNAV_EVAL_BIN), or the debug build."""
    path = Path(os.environ.get("UWNAV_EVAL_BIN", ROOT / "target" / "debug" / "uwnav-eval"))
    if not path.is_file():
        message = f"{path} is missing: cargo build -p uw-cli --bin uwnav-eval"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    return path


@pytest.fixture(scope="session")
def sim_run(uwnav, tmp_path_factory) -> Path:
    """`uwnav run --sim 1 --duration 20`, lockstep so the run is reproducible."""
    out = tmp_path_factory.mktemp("run-sim1")
    subprocess.run(
        [uwnav, "run", "--sim", "1", "--duration", "20", "--lockstep", "--out", out, "--force"],
        check=True,
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        timeout=600,
    )
    return out
