"""How a sweep picks its engine and cuts its runs into chunks (tools/sweep/plan.py,
tools/sweep/engine.py): unit tests of that logic, no process started."""

from __future__ import annotations

import pytest

from tools.sweep import engine as se
from tools.sweep import grid
from tools.sweep import plan as sp
from world import batch

from .conftest import TEN, TWO


def plan_of(tmp_path, config=TWO, varies=("latency.peer.delay=0:0.1:0.05",), seeds=2,
            overrides=("scenario.duration=2",)):
    return sp.plan(str(config), [grid.parse_vary(v) for v in varies], methods=["rvf", "rpa"],
                   seeds=seeds, out=tmp_path, base_overrides=list(overrides))


def test_plan_loads_each_point_as_its_scenario(tmp_path):
    pl = plan_of(tmp_path)
    assert len(pl.points) == len(pl.scenarios) == 3 * 2 * 2
    for p, sc in zip(pl.points, pl.scenarios, strict=True):
        assert sc.control.method == p.method
        assert sc.latency.seed == p.seed
        assert sc.latency.peer.delay == p.values[0]
        assert sc.duration == 2.0


def test_auto_takes_the_batched_engine_and_batch_refusal_is_a_line(tmp_path, monkeypatch):
    pl = plan_of(tmp_path)
    assert sp.choose_engine("auto", pl, distributed=False) == ("batch", None)
    assert sp.choose_engine("reference", pl, distributed=False) == ("reference", None)
    assert sp.choose_engine("auto", pl, distributed=True) == ("launch", None)
    with pytest.raises(grid.SweepError, match="--distributed"):
        sp.choose_engine("batch", pl, distributed=True)
    # an engine that refuses the grid: auto falls back and says why, batch is an error
    from world import batch

    monkeypatch.setattr(batch, "batchable", lambda scs: "a reason of the engine's")
    engine, note = sp.choose_engine("auto", pl, distributed=False)
    assert engine == "reference"
    assert note.startswith("sweep: on the reference simulator") and "a reason of the" in note
    assert "\n" not in note
    with pytest.raises(grid.SweepError, match="^--engine batch: .*a reason of the engine's$"):
        sp.choose_engine("batch", pl, distributed=False)


def test_chunks_hold_one_shape_at_most_max_batch_and_share_the_workers(tmp_path):
    pl = plan_of(tmp_path, varies=("latency.peer.delay=0:0.9:0.1", "scenario.duration=1:2:1"),
                 seeds=3, overrides=())  # 10 x 2 durations x 2 methods x 3 seeds = 120 runs
    keys = [p.key() for p in pl.points]
    chunks = se.make_chunks(keys, pl.scenarios, "batch", slots=2, max_batch=25)
    assert sorted(k for c in chunks for k in c.keys) == sorted(keys)  # every run, once
    for c in chunks:
        assert 1 <= len(c.keys) <= 25
        assert len({sc.duration for sc in c.scenarios}) == 1  # one duration per chunk
        assert batch.batchable(list(c.scenarios)) is None  # the engine takes it whole
        assert [sc.latency.seed for sc in c.scenarios] == [int(k[-1]) for k in c.keys]
    assert len(chunks) == 6  # 60 runs per duration: 25 + 25 + 10, twice
    assert [c.index for c in chunks] == list(range(6))
    # a small grid is split between the workers, not given to one
    one = [i for i, sc in enumerate(pl.scenarios) if sc.duration == 1.0][:20]
    small = se.make_chunks([keys[i] for i in one], [pl.scenarios[i] for i in one], "batch",
                           slots=2, max_batch=250)
    assert [len(c.keys) for c in small] == [10, 10]
    # the reference engine runs one scenario per chunk, so rows come back one by one
    ref = se.make_chunks(keys, pl.scenarios, "reference", slots=2, max_batch=25)
    assert len(ref) == 120 and all(len(c.keys) == 1 for c in ref)


def test_a_chunk_runs_to_the_rows_of_its_points(tmp_path):
    pl = plan_of(tmp_path, config=TEN, varies=("controller.epsilon=5:30:25",), seeds=1,
                 overrides=("scenario.duration=0.5", "latency.peer.jitter=0.02"))
    keys = [p.key() for p in pl.points]
    [chunk] = se.make_chunks(keys, pl.scenarios, "batch", slots=1)
    seen = []
    rows = se.run_chunk(chunk)
    ref = se.summarize(chunk.scenarios, "reference", progress=seen.append)
    assert seen == [1, 2, 3, 4]
    assert rows == [[*k, *grid.metric_cells(s)] for k, s in zip(keys, ref, strict=True)]
    assert len(rows[0]) == len(pl.cols)


def test_a_resumed_sweep_ends_with_its_rows_in_grid_order(tmp_path, capsys):
    """Rows are written as chunks come back (and a resumed sweep appends): once it is over,
    results.csv is in the grid's order (issue 23), whatever order they came in."""
    import csv

    from tools import cli

    def sweep(vary: str) -> list[tuple[str, str, str]]:
        rc = cli.main(["sweep", str(TWO), "--vary", vary, "--methods", "rvf,rpa", "--seeds",
                       "2", "--set", "scenario.duration=0.2", "--engine", "reference",
                       "--out", str(tmp_path)])
        assert rc == 0, capsys.readouterr().err
        with open(tmp_path / "results.csv", newline="") as f:
            return [(r["controller.eta"], r["method"], r["seed"]) for r in csv.DictReader(f)]

    assert sweep("controller.eta=2:2:1") == [("2.0", m, s) for m in ("rvf", "rpa")
                                             for s in ("0", "1")]
    rows = sweep("controller.eta=1:3:1")  # eta = 2's rows were there first
    assert rows == [(e, m, s) for e in ("1.0", "2.0", "3.0") for m in ("rvf", "rpa")
                    for s in ("0", "1")]
