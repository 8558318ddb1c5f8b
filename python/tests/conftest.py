"""Shared fixtures of the informarl tests."""

import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
#: The trained checkpoint built into the repository (N=3 Target, greedy S ~99%).
ASSET = ROOT / "trainer" / "assets" / "target-n3-trained.safetensors"

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))


@pytest.fixture(scope="session")
def asset() -> pathlib.Path:
    assert ASSET.is_file(), f"missing test checkpoint {ASSET}"
    return ASSET
