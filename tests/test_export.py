"""`gapref export RUN OUT`: every label as JSON Lines or CSV, consistent while others write."""

from __future__ import annotations

import ast
import csv
import json
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import cast

import numpy as np
import pytest

from gapref.cli import main
from gapref.data.store import PreferenceStore
from gapref.export import EXPORT_COLUMNS
from gapref.types import Label, Segment


def make_run(tmp_path: Path, queries: int) -> tuple[Path, list[int]]:
    """A run folder whose store holds ``queries`` pending human queries."""
    rng = np.random.default_rng(0)
    run = tmp_path / "run"
    segment = Segment(
        rng.standard_normal((4, 3)).astype(np.float32),
        rng.standard_normal((4, 2)).astype(np.float32),
        np.zeros(4, np.float32),
        np.zeros((4, 5)),
    )
    with PreferenceStore(run / "prefs.sqlite") as store:
        seg1, seg2 = store.add_segments([segment, segment])
        ids = store.add_queries([(seg1, seg2)] * queries, round=0)
    return run, ids


def test_jsonl_and_csv_hold_every_label_with_its_history(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run, (q1, q2, q3) = make_run(tmp_path, 3)
    with PreferenceStore(run / "prefs.sqlite") as store:
        store.answer(q1, Label(p=1.0, source="human", seconds=3.5, labeler="ann"))
        store.answer(q2, Label(p=None, source="human", seconds=9.0, labeler="bob"))
        store.undo(q1)
        store.answer(q1, Label(p=0.0, source="human", seconds=2.0, labeler="ann"))
        store.answer(q3, Label(p=0.5, source="discriminator"))

    assert main(["export", str(run), str(tmp_path / "labels.jsonl")]) == 0
    assert "wrote 4 labels (3 active" in capsys.readouterr().out
    rows = [json.loads(x) for x in (tmp_path / "labels.jsonl").read_text().splitlines()]
    assert [tuple(r) for r in rows] == [EXPORT_COLUMNS] * 4
    assert not any(r["second_opinion"] for r in rows)
    assert [(r["query_id"], r["p"], r["source"], r["labeler"], r["active"]) for r in rows] == [
        (q1, 1.0, "human", "ann", False),
        (q2, None, "human", "bob", True),
        (q1, 0.0, "human", "ann", True),
        (q3, 0.5, "discriminator", "", True),
    ]
    assert rows[0]["seconds"] == 3.5 and (rows[0]["seg1"], rows[0]["seg2"]) == (1, 2)
    assert rows[0]["created_utc"].endswith("+00:00")

    assert main(["export", str(run), str(tmp_path / "labels.csv")]) == 0
    with (tmp_path / "labels.csv").open(newline="") as file:
        table = list(csv.DictReader(file))
    assert [r["p"] for r in table] == ["1.0", "", "0.0", "0.5"]
    assert [r["active"] for r in table] == ["False", "True", "True", "True"]


WRITER = """
import sys, time
from gapref.data.store import PreferenceStore
from gapref.types import Label
store = PreferenceStore(sys.argv[1])
n = int(sys.argv[2])
for i, q in enumerate(range(1, n + 1)):
    store.answer(q, Label(p=1.0, source="human", seconds=float(i), labeler="ann"))
    if i == 10:
        print("started", flush=True)
    if i + 1 == n // 2:  # half written: wait for the test, then write the rest slowly
        print("half", flush=True)
        sys.stdin.readline()
    if i + 1 > n // 2:
        time.sleep(0.01)
"""


def test_an_export_while_another_process_writes_is_a_consistent_snapshot(tmp_path: Path) -> None:
    run, ids = make_run(tmp_path, 400)
    writer = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(WRITER), str(run / "prefs.sqlite"), str(len(ids))],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert writer.stdin is not None and writer.stdout is not None
    assert writer.stdout.readline().strip() == "started"

    def export(k: int) -> int:
        out = tmp_path / f"copy{k}.jsonl"
        assert main(["export", str(run), str(out)]) == 0
        rows = [json.loads(x) for x in out.read_text().splitlines()]
        # A snapshot: a prefix of the writer's labels, none half-written, none skipped.
        assert [r["label_id"] for r in rows] == list(range(1, len(rows) + 1))
        assert [r["seconds"] for r in rows] == [float(i) for i in range(len(rows))]
        return len(rows)

    sizes = [export(0)]
    assert writer.stdout.readline().strip() == "half"
    sizes.append(export(1))
    assert sizes[1] == len(ids) // 2  # the writer holds its store open, paused mid-stream
    writer.stdin.write("go\n")
    writer.stdin.flush()
    overlapped = []  # exports that ended while the writer was still writing
    for k in range(2, 8):
        sizes.append(export(k))
        if writer.poll() is None and sizes[-1] < len(ids):
            overlapped.append(sizes[-1])
    assert writer.wait(timeout=120) == 0
    assert sizes == sorted(sizes) and sizes[0] >= 10
    assert overlapped, f"no export overlapped the writer's second half: {sizes}"
    final = tmp_path / "final.csv"
    assert main(["export", str(run), str(final)]) == 0
    assert len(final.read_text().splitlines()) == len(ids) + 1  # the header, then every label


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["{tmp}/nothing", "{tmp}/out.csv"], "run directory {tmp}/nothing does not exist"),
        (["{tmp}", "{tmp}/out.csv"], "holds no prefs.sqlite"),
        (["{run}", "{tmp}/out.txt"], "cannot be told from its suffix '.txt'"),
        (["{run}", "{tmp}/out"], "suffix '(none)'"),
        (["{run}", "{tmp}/out.csv", "--format", "xml"], "--format 'xml' is not accepted"),
        (["{run}", "{tmp}"], "is a directory"),
        (["{run}", "{tmp}/missing/out.csv"], "the folder {tmp}/missing does not exist"),
        (["{run}", "{tmp}/exists.csv"], "exists; pass --overwrite"),
        (["{run}", "{run}/prefs.sqlite", "--format", "csv", "--overwrite"], "would replace"),
    ],
)
def test_bad_exports_are_one_sentence_and_write_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], needle: str
) -> None:
    run, _ = make_run(tmp_path, 1)
    (tmp_path / "exists.csv").write_text("keep me\n")
    before = sorted(p.name for p in tmp_path.rglob("*"))
    store_bytes = (run / "prefs.sqlite").read_bytes()
    fill = {"tmp": str(tmp_path), "run": str(run)}
    assert main(["export", *(a.format(**fill) for a in args)]) == 2
    err = capsys.readouterr().err
    assert needle.format(**fill) in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.rglob("*")) == before
    assert (tmp_path / "exists.csv").read_text() == "keep me\n"
    assert (run / "prefs.sqlite").read_bytes() == store_bytes


def test_a_foreign_database_is_refused_unchanged(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    run.mkdir()
    with sqlite3.connect(run / "prefs.sqlite") as conn:
        conn.execute("CREATE TABLE notes(text TEXT)")
    before = (run / "prefs.sqlite").read_bytes()
    assert main(["export", str(run), str(tmp_path / "out.csv")]) == 2
    err = capsys.readouterr().err
    assert "not a gapref preference store" in err and "Traceback" not in err
    assert (run / "prefs.sqlite").read_bytes() == before
    assert not (tmp_path / "out.csv").exists()


def test_second_opinions_are_exported_beside_the_labels(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run, (q1, q2) = make_run(tmp_path, 2)
    with PreferenceStore(run / "prefs.sqlite") as store:
        store.answer(q1, Label(p=1.0, source="human", seconds=3.0, labeler="ann"))
        store.second.add(q1, Label(p=0.0, source="human", seconds=4.0, labeler="bob"))
        store.answer(q2, Label(p=0.5, source="human", seconds=2.0, labeler="bob"))
    assert main(["export", str(run), str(tmp_path / "labels.csv")]) == 0
    assert "wrote 2 labels (2 active, the rest undone) and 1 second opinions" in (
        capsys.readouterr().out
    )
    with (tmp_path / "labels.csv").open(newline="") as file:
        table = list(csv.DictReader(file))
    assert [(r["query_id"], r["p"], r["labeler"], r["second_opinion"]) for r in table] == [
        (str(q1), "1.0", "ann", "False"),
        (str(q1), "0.0", "bob", "True"),
        (str(q2), "0.5", "bob", "False"),
    ]
    assert table[1]["label_id"] == "" and table[1]["seconds"] == "4.0"


HEAVY = ("jax", "jaxlib", "flax", "optax", "mujoco", "gymnasium")


def _help(command: str) -> str:
    return (
        "from gapref.cli import main\n"
        f"try:\n    main([{command!r}, '--help'])\nexcept SystemExit:\n    pass"
    )


#: ``gapref label RUN`` on a run with a store, its page's server replaced by a line saying
#: which task it would have served.
_LABEL = """
import json, pathlib, tempfile
import gapref.web.app
from gapref.cli import main
from gapref.data.store import PreferenceStore
run = pathlib.Path(tempfile.mkdtemp()) / "run"
PreferenceStore(run / "prefs.sqlite").close()
(run / "config.json").write_text(json.dumps({"env": "Hopper-v5", "task": None}))
gapref.web.app.serve = lambda *a, task, **k: print("served:", task)
assert main(["label", str(run)]) == 0
"""

#: ``gapref plot GRID`` on a finished grid of one cell.
_PLOT = """
import json, pathlib, tempfile
from gapref.cli import main
cell = pathlib.Path(tempfile.mkdtemp()) / "grid" / "Hopper-v5" / "real-reward" / "s0"
cell.mkdir(parents=True)
(cell / "config.json").write_text(json.dumps({"env": "Hopper-v5", "seed": 0}))
rows = [{"step": 1000, "time": 1, "eval/return_mean": 5.0}, {"step": 1000, "done": True}]
(cell / "metrics.jsonl").write_text("".join(json.dumps(r) + "\\n" for r in rows))
assert main(["plot", str(cell.parents[2]), "--allow-mixed-versions"]) == 0
"""


@pytest.mark.parametrize(
    "code",
    [
        _help("export"),
        _help("label"),
        _help("eval"),
        _LABEL,
        _PLOT,
        "import gapref.web.app",
        "import gapref.data.replay, gapref.data.segments, gapref.data.store",
    ],
    ids=[
        "gapref export --help",
        "gapref label --help",
        "gapref eval --help",
        "gapref label RUN",
        "gapref plot GRID",
        "the labeling page's server",
        "the data layer (replay, segments, store)",
    ],
)
def test_the_light_commands_import_no_learner(code: str) -> None:
    """Exporting labels, serving the page of a run, tabulating a finished grid and asking a
    command's help need neither JAX nor MuJoCo, and nor does the data layer: a fresh
    interpreter that runs only them has loaded none of those packages."""
    assert _loaded(code, HEAVY) == []


#: What only a run's report and a grid's tables need.
TABLES = (
    "matplotlib",
    "scipy.stats",
    "gapref.experiments.aggregate",
    "gapref.experiments.reproduce",
)


def test_train_parses_its_flags_without_the_grids_tables_and_plots() -> None:
    """``gapref train --help`` (and so every run's start) loads no matplotlib, no scipy.stats
    and none of gapref.experiments' tables: a run imports them only to write its report."""
    assert _loaded(_help("train"), TABLES) == []


def _loaded(code: str, names: tuple[str, ...]) -> list[str]:
    """Those of ``names`` (packages or modules) that a fresh interpreter running ``code``
    has loaded, themselves or a submodule of theirs."""
    probe = textwrap.dedent(
        f"""
        import sys
        {textwrap.indent(code, "        ").strip()}
        names = {names!r}
        print(sorted(n for n in names if any(m == n or m.startswith(n + ".") for m in sys.modules)))
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True
    ).stdout
    return cast(list[str], ast.literal_eval(out.strip().splitlines()[-1]))


def test_a_fits_verdict_sits_beside_the_label_which_it_never_changes(tmp_path: Path) -> None:
    """Label selection marks labels set aside or flipped; the answers stay as given, an undone
    label keeps no verdict of the new answer's, and the next fit's verdict replaces the last."""
    run, (q1, q2, q3) = make_run(tmp_path, 3)
    with PreferenceStore(run / "prefs.sqlite") as store:
        for q in (q1, q2, q3):
            store.answer(q, Label(p=1.0, source="simulated_human", seconds=5.0))
        store.verdicts.record([q1, q2, q3], ["trained", "set aside", "flipped"], fit=1)
        with pytest.raises(ValueError, match="not among"):
            store.verdicts.record([q1], ["deleted"], fit=2)
        store.undo(q3)
        store.answer(q3, Label(p=0.0, source="simulated_human", seconds=5.0))
        store.verdicts.record([q1, q2], ["set aside", "trained"], fit=2)

    out = tmp_path / "labels.csv"
    assert main(["export", str(run), str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert [(r["query_id"], r["p"], r["active"], r["verdict"]) for r in rows] == [
        (str(q1), "1.0", "True", "set aside"),
        (str(q2), "1.0", "True", "trained"),
        (str(q3), "1.0", "False", "flipped"),  # the undone answer, as the first fit judged it
        (str(q3), "0.0", "True", ""),  # the new answer: no fit has judged it yet
    ]


def test_a_store_from_before_verdicts_exports_with_the_column_empty(tmp_path: Path) -> None:
    run, (q1,) = make_run(tmp_path, 1)
    with PreferenceStore(run / "prefs.sqlite") as store:
        store.answer(q1, Label(p=1.0, source="human", seconds=1.0, labeler="ann"))
    with sqlite3.connect(run / "prefs.sqlite") as conn:
        conn.execute("DROP TABLE label_verdicts")
    assert main(["export", str(run), str(tmp_path / "labels.jsonl")]) == 0
    (row,) = [json.loads(x) for x in (tmp_path / "labels.jsonl").read_text().splitlines()]
    assert row["verdict"] == "" and row["p"] == 1.0
