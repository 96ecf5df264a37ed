"""Shared fixtures: a tiny study configuration that every study/CLI test can afford to run."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bots_engine.config import StudyConfig

# pytest-xdist already runs one worker per core; extra intra-op threads only oversubscribe the CPUs
# (and make GP fits orders of magnitude slower when the cores are busy)
torch.set_num_threads(1)

TINY = {
    "name": "tiny",
    "schedule": {"mrt_size": 4, "sobol_size": 4, "batch_sizes": "R4B3", "episode_length": 10},
    "optimiser": {
        "mc_samples": 32,
        "num_restarts": 2,
        "raw_samples": 32,
        "max_iterations": 20,
        "ts_candidates": 200,
        "recommendation_participants": 10,
    },
}

TINY_TOML = """\
name = "tiny"
seed = 3

[schedule]
mrt_size = 4
sobol_size = 4
batch_sizes = "R4B3"
episode_length = 10

[optimiser]
method = "turbo-qei"
mc_samples = 32
num_restarts = 2
raw_samples = 32
max_iterations = 20
ts_candidates = 200
recommendation_participants = 10
"""


@pytest.fixture
def tiny_config() -> StudyConfig:
    """MRT 4, Sobol 4, two BO rounds of 3 (R4B3), 10-day episodes, cheap acquisition settings."""
    return StudyConfig.from_dict(TINY)


@pytest.fixture
def tiny_toml(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY_TOML, encoding="utf-8")
    return path


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


# ----------------------------------------------------------------------------- study stores (tests/test_storage_*.py)
@pytest.fixture
def db(tmp_path, tiny_config):
    """A tiny study store with round 0 (MRT, slots 0..3, 10 days) proposed."""
    from bots_engine import storage

    path = tmp_path / "study.db"
    storage.create_study(tiny_config, path)
    storage.next_round(path, tmp_path / "round")
    return path


@pytest.fixture
def study(tmp_path, tiny_config):
    """A tiny study with rounds 0 (MRT) and 1 (Sobol) recorded by rehearsal."""
    from bots_engine import storage

    db = tmp_path / "s.db"
    storage.create_study(tiny_config, db)
    for _ in range(2):
        storage.next_round(db, tmp_path / "round")
        assert storage.simulate_round(db).status == "recorded"
    return db


@pytest.fixture
def downloads(monkeypatch):
    """Every file handed to a download button: ``{file name: bytes}``."""
    from streamlit.runtime.memory_media_file_storage import MemoryMediaFileStorage

    got: dict[str, bytes] = {}
    original = MemoryMediaFileStorage.load_and_get_id

    def spy(self, path_or_data, mimetype, kind, filename=None):
        if filename is not None and isinstance(path_or_data, (bytes, str)):
            got[filename] = path_or_data if isinstance(path_or_data, bytes) else path_or_data.encode("utf-8")
        return original(self, path_or_data, mimetype, kind, filename)

    monkeypatch.setattr(MemoryMediaFileStorage, "load_and_get_id", spy)
    return got


@pytest.fixture(scope="module")
def rehearsed_base(tmp_path_factory):
    """The tiny study with rounds 0 and 1 recorded by rehearsal, made once per module; copy it (``study_copy``)."""
    from storage_testing import rehearsed_study

    return rehearsed_study(tmp_path_factory.mktemp("base"))


@pytest.fixture
def study_copy(rehearsed_base, tmp_path):
    """A fresh copy of ``rehearsed_base`` for one test to change."""
    import shutil

    db = tmp_path / "s.db"
    shutil.copyfile(rehearsed_base, db)
    return db
