"""Shared fixtures: the real exported models, real images, the shared data folder; the tiers.

Tiers (markers in pyproject.toml): a test is in the integration tier when it is marked
``integration``, sits in one of ``INTEGRATION_MODULES`` or uses a fixture that exports
models or fetches assets (``INTEGRATION_FIXTURES``; marked here at collection); in the
runtime tier when it is marked ``runtime`` or sits in one of ``RUNTIME_MODULES`` (threads,
sockets, subprocesses, sleeps); ``realtime`` tests assert on the wall clock. Everything
else is the unit tier: numpy only, no models, torch or network,
run first by ``make test`` (``make test-unit``: ``EDGE_APP_UNIT_ONLY=1``, under which torch
and ultralytics cannot be imported and the model fixtures fail, so a unit test that
reaches for them fails instead of exporting).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from edge_app.config import load_config

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"
UNIT_ONLY = os.environ.get("EDGE_APP_UNIT_ONLY") == "1"
INTEGRATION_FIXTURES = {"models_dir", "detector", "bus_bgr", "zidane_bgr", "vtest", "rgbd_scene"}
# Whole modules outside the unit tier (one list, so the tiers are read in one place).
INTEGRATION_MODULES = {  # models, video, torch, matplotlib, rendering
    "test_embedder", "test_embedder_osnet", "test_eval_ccf", "test_plots", "test_scenes"}
RUNTIME_MODULES = {  # the runtime and service: threads, sockets, subprocesses, sleeps
    "test_control", "test_control_access", "test_control_fuzz", "test_fastdds", "test_foxglove", "test_imports",
    "test_outputs", "test_realsense",
    "test_pose_input", "test_providers", "test_reliability_edges", "test_reliability_inference",
    "test_reliability_models", "test_reliability_outputs", "test_reliability_sources",
    "test_restarts", "test_ros2_dds", "test_runtime_pipeline", "test_service", "test_systemd_unit"}
NOT_IN_THE_UNIT_TIER = ("torch", "torchvision", "ultralytics", "onnx", "onnxconverter_common")


def pytest_collection_modifyitems(config, items):
    for item in items:
        module = item.module.__name__.rpartition(".")[2]
        if module in RUNTIME_MODULES and not item.get_closest_marker("runtime"):
            item.add_marker(pytest.mark.runtime)
        if (module in INTEGRATION_MODULES or INTEGRATION_FIXTURES & set(item.fixturenames)) \
                and not item.get_closest_marker("integration"):
            item.add_marker(pytest.mark.integration)


def _not_in_unit_tier(what: str):
    if UNIT_ONLY:
        pytest.fail(f"unit tier: this test needs {what}; mark it integration")


# What each part of ../shared/data is and where it comes from (its README has the details).
SHARED_SOURCES = {
    "mot15": "MOT Challenge 2015 sequences (motchallenge.net) with SORT's public detections",
    "groups": "ETH/UCY group trajectories (BIWI ETH and Hotel, UCY Zara01) with their group annotations",
    "reid/ccf": "the ccf person-following re-ID crops (one target, look-alike distractors)",
}


def shared_missing(part: str = "") -> str | None:
    """One line naming what is missing and where it comes from, or None when it is there."""
    path = SHARED_DATA / part if part else SHARED_DATA
    if path.is_dir():
        return None
    what = SHARED_SOURCES.get(part, "the project's real evaluation data (MOT15, ETH/UCY groups, ccf crops)")
    return (f"needs ../shared/data{'/' + part if part else ''}: {what}, kept beside the repository "
            f"(not part of a clone)")


def pytest_configure(config):
    config.addinivalue_line("markers", "shared_data(part): needs ../shared/data/<part>; skipped, with "
                                       "one line saying what and from where, when it is not there")
    if UNIT_ONLY:
        for name in NOT_IN_THE_UNIT_TIER:
            sys.modules[name] = None   # import raises ImportError


# Optional packages a test may need, and where they come from: in a venv made with only
# `pip install '.[cpu,dev]'` the tests that need one skip with that line; `make test`
# installs them all (nothing skips there for want of a package).
OPTIONAL_PACKAGES = {
    "torch": "the export extra (pip install '.[export]') to export models/ (or copy an exported models/)",
    "onnx": "the export extra (pip install '.[export]')",
    "ultralytics": "`make setup` (ultralytics is installed --no-deps for the export step)",
    "trackeval": "`make setup` (trackeval is installed --no-deps; HOTA)",
    "pycocotools": "`make setup` (pycocotools, detection AP)",
    "mcap": "the robot extra (pip install '.[robot]')",
    "mcap_ros2": "the robot extra (pip install '.[robot]')",
    "matplotlib": "the plots extra (pip install '.[plots]')",
    "depthai": "the oak extra (pip install '.[oak]')",
    "rosbags": "the ros2 extra (pip install '.[ros2]')",
    "cyclonedds": "the ros2 extra (pip install '.[ros2]')",
    "foxglove": "the foxglove extra (pip install '.[foxglove]')",
    "pyrealsense2": "the realsense extra (pip install '.[realsense]')",
}


def _optional_missing(e: BaseException):
    # CI installs every extra: a missing one is an error there (tests/optional.py); the unit
    # tier blocks torch on purpose, so a unit test that reaches for it fails
    if os.environ.get("CI") or UNIT_ONLY:
        return None
    if isinstance(e, ModuleNotFoundError) and e.name:
        where = OPTIONAL_PACKAGES.get(e.name.split(".")[0])
        if where:
            return f"needs {e.name.split('.')[0]}, not installed: {where}"
    return None


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item):
    for mark in item.iter_markers("shared_data"):
        why = shared_missing(*mark.args)
        if why:
            pytest.skip(why)
    try:
        return (yield)
    except ModuleNotFoundError as e:
        _skip_if_optional(e)
        raise


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    try:
        return (yield)
    except ModuleNotFoundError as e:
        _skip_if_optional(e)
        raise


def _skip_if_optional(e: ModuleNotFoundError) -> None:
    """A package of an optional extra is missing: skip with the line naming the extra."""
    why = _optional_missing(e)
    if why:
        pytest.skip(why)


@pytest.fixture(scope="session")
def cfg():
    return load_config()


@pytest.fixture(scope="session")
def cache_dir(cfg) -> str:
    return cfg.export.cache_dir


@pytest.fixture(scope="session")
def models_dir(cfg) -> Path:
    """``models/`` with every model exported (``make test`` exports before the integration
    tier; this only fills gaps)."""
    _not_in_unit_tier("the exported models")
    models = ROOT / "models"
    try:
        from export.run import run_export

        run_export(load_config(overrides={"export": {"models_dir": str(models)}}))
    except ModuleNotFoundError as e:
        # no export extra: an exported models/ (copied, or from `make models`) is used as it is
        if not (models / "manifest.json").is_file() or not _optional_missing(e):
            raise
    return models


@pytest.fixture(scope="session")
def shared_data() -> Path:
    why = shared_missing()
    if why:
        pytest.skip(why)
    return SHARED_DATA


@pytest.fixture(scope="session")
def bus_bgr(cache_dir):
    _not_in_unit_tier("the ultralytics images")
    from export.data import ultralytics_image

    return ultralytics_image("bus.jpg", cache_dir)


@pytest.fixture(scope="session")
def zidane_bgr(cache_dir):
    _not_in_unit_tier("the ultralytics images")
    from export.data import ultralytics_image

    return ultralytics_image("zidane.jpg", cache_dir)


@pytest.fixture(scope="session")
def vtest(cache_dir) -> Path:
    _not_in_unit_tier("vtest.avi")
    from export.data import vtest_path

    return vtest_path(cache_dir)


@pytest.fixture(scope="session")
def detector(cfg, models_dir):
    from edge_app.inference.pose import PoseDetector

    return PoseDetector(models_dir, cfg.detector, cfg.inference)


@pytest.fixture(scope="session")
def rgbd_scene(tmp_path_factory, shared_data, cfg) -> Path:
    """A small made scene with depth, robot poses and people walking (zara01, following camera,
    320x240, 30 frames): what the robot-interface tests replay through the pipeline."""
    from edge_app.cli_scenes import make_scene_files
    from edge_app.eval.scenes_settings import ScenesSettings
    from edge_app.eval.sprites import CROWD, SpriteBank, ccf_sprites

    s = ScenesSettings(image_width=320, image_height=240, focal_px=230.0, window_frames=30, min_target_s=4.0,
                       first_crossing_s=1.0, background_still="floor", background_following="floor")
    bank = SpriteBank()
    ccf_sprites(str(shared_data / "reid" / "ccf"), s, bank)
    bank.add("crowd-ccf", CROWD, bank.identities["ccf-neg-01"][:4])
    out = tmp_path_factory.mktemp("rgbd") / "zara01-following"
    make_scene_files(str(shared_data / "groups" / "zara01"), "following", 3, str(out), cfg, bank=bank, settings=s)
    return out


@pytest.fixture(scope="session")
def fastdds_reader(tmp_path_factory) -> Path:
    """tests/fastdds_reader.cpp compiled against Debian's Fast DDS (libfastrtps-dev, g++; .ci/run
    installs them): a reader set up as rmw_fastrtps sets up a subscription."""
    import os
    import shutil
    import subprocess

    have = shutil.which("g++") and Path("/usr/include/fastdds/dds/subscriber/DataReader.hpp").is_file()
    if not have:
        if os.environ.get("CI"):
            pytest.fail("CI must have Debian's libfastrtps-dev and g++ (.ci/run installs them)")
        pytest.skip("Debian's libfastrtps-dev / g++ not installed (apt-get install libfastrtps-dev g++)")
    exe = tmp_path_factory.mktemp("fastdds") / "fastdds_reader"
    subprocess.run(["g++", "-std=c++17", "-O1", "-o", str(exe), str(ROOT / "tests" / "fastdds_reader.cpp"),
                    "-lfastrtps", "-lfastcdr"], check=True, capture_output=True, timeout=600)
    return exe
