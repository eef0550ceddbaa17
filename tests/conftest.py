"""Shared fixtures: the real exported models, real images, the shared data folder."""
from __future__ import annotations

from pathlib import Path

import pytest

from edge_app.config import load_config

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def cfg():
    return load_config()


@pytest.fixture(scope="session")
def cache_dir(cfg) -> str:
    return cfg.export.cache_dir


@pytest.fixture(scope="session")
def models_dir(cfg) -> Path:
    """``models/`` with every model exported (``make test`` exports first; this only fills gaps)."""
    from export.run import run_export

    models = ROOT / "models"
    run_export(load_config(overrides={"export": {"models_dir": str(models)}}))
    return models


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.fail(f"{SHARED_DATA} is missing: the shared data folder must sit beside the repo")
    return SHARED_DATA


@pytest.fixture(scope="session")
def bus_bgr(cache_dir):
    from export.data import ultralytics_image

    return ultralytics_image("bus.jpg", cache_dir)


@pytest.fixture(scope="session")
def zidane_bgr(cache_dir):
    from export.data import ultralytics_image

    return ultralytics_image("zidane.jpg", cache_dir)


@pytest.fixture(scope="session")
def vtest(cache_dir) -> Path:
    from export.data import vtest_path

    return vtest_path(cache_dir)


@pytest.fixture(scope="session")
def detector(cfg, models_dir):
    from edge_app.inference.pose import PoseDetector

    return PoseDetector(models_dir, cfg.detector, cfg.inference)
