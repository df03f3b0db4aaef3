"""Property tests: every invalid value is refused with a sentence naming it, nothing stored."""

from __future__ import annotations

import math
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gapref.config import ConfigError, override, train_config
from gapref.data.store import PreferenceStore
from gapref.presets import METHODS
from gapref.types import LABEL_SOURCES, Label, Segment
from gapref.validate import validate_train

# Its module fixtures are costly: every test of this file runs in one test process.
pytestmark = pytest.mark.xdist_group("fuzz")

EXAMPLES = 300

# (field, flag, strategy of invalid values)
INVALID = [
    ("steps", "--steps", st.integers(max_value=0)),
    ("num_envs", "--num-envs", st.integers(max_value=0)),
    ("segment_length", "--segment-length", st.integers(min_value=1001) | st.integers(max_value=0)),
    ("label_budget", "--label-budget", st.integers(max_value=0)),
    ("labels_initial", "--labels-initial", st.integers(max_value=0)),
    ("seed", "--seed", st.integers(max_value=-1)),
    (
        "gamma",
        "--gamma",
        st.floats(min_value=1.0001) | st.floats(max_value=0.0) | st.just(math.nan),
    ),
    ("lr", "--lr", st.floats(max_value=0.0) | st.just(math.inf) | st.just(math.nan)),
    (
        "teacher_eps_mistake",
        "--teacher-eps-mistake",
        st.floats(min_value=1.0001, allow_infinity=False) | st.floats(max_value=-0.0001),
    ),
    (
        "gan_confidence",
        "--gan-confidence",
        st.floats(max_value=0.4999) | st.floats(min_value=1.0001),
    ),
    (
        "method",
        "--method",
        st.text(min_size=1).filter(lambda s: s not in METHODS),
    ),
    ("env", "--env", st.text(min_size=1, max_size=30)),
]


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_invalid_config_values_are_refused_by_name(data: st.DataObject, tmp_path_factory) -> None:  # type: ignore[no-untyped-def]
    field, flag, strategy = data.draw(st.sampled_from(INVALID))
    value = data.draw(strategy)
    cfg = override(train_config(out=Path("/nonexistent/never-written")), **{field: value})
    with pytest.raises(ConfigError) as err:
        validate_train(cfg)
    message = str(err.value)
    assert flag in message and "\n" not in message


def _segment(rng: np.random.Generator) -> Segment:
    return Segment(
        obs=rng.normal(size=(5, 3)).astype(np.float32),
        act=rng.normal(size=(5, 2)).astype(np.float32),
        true_reward=rng.normal(size=5).astype(np.float32),
        sim_state=rng.normal(size=(5, 4)),
    )


payloads = st.builds(
    Label,
    p=st.none() | st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([0.0, 0.5, 1.0]),
    source=st.sampled_from(LABEL_SOURCES) | st.text(max_size=12),
    seconds=st.floats(allow_nan=True, allow_infinity=True),
    labeler=st.text(max_size=120),
)


def _label_rows(path: Path) -> list[tuple]:
    with sqlite3.connect(path) as conn:
        return conn.execute("SELECT * FROM labels ORDER BY id").fetchall()


@pytest.fixture(scope="module")
def fuzz_store(tmp_path_factory: pytest.TempPathFactory) -> PreferenceStore:
    store = PreferenceStore(tmp_path_factory.mktemp("fuzz") / "prefs.sqlite")
    rng = np.random.default_rng(0)
    ids = store.add_segments([_segment(rng) for _ in range(2)])
    store.add_queries([(ids[0], ids[1])] * (EXAMPLES + 10), round=0)
    return store


@settings(max_examples=EXAMPLES, deadline=None)
@given(label=payloads, query=st.integers(min_value=-5, max_value=EXAMPLES + 20))
def test_label_payloads_are_stored_or_refused_cleanly(
    fuzz_store: PreferenceStore, label: Label, query: int
) -> None:
    before = _label_rows(fuzz_store.path)
    valid = (
        (label.p is None or (math.isfinite(label.p) and 0.0 <= label.p <= 1.0))
        and label.source in LABEL_SOURCES
        and math.isfinite(label.seconds)
        and label.seconds >= 0
        and len(label.labeler) <= 100
    )
    try:
        stored = fuzz_store.answer(query, label)
    except (ValueError, KeyError) as err:
        assert not valid or not 1 <= query <= EXAMPLES + 10
        assert str(err) and "Traceback" not in str(err)
        assert _label_rows(fuzz_store.path) == before  # byte for byte
        return
    assert valid
    after = _label_rows(fuzz_store.path)
    assert after[: len(before)] == before  # nothing earlier touched
    assert len(after) == len(before) + (1 if stored else 0)
