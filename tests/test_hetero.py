"""Heterogeneous agents (issue 19, docs/heterogeneous.md): per-agent values in scenarios, each
agent's own law in every engine, the per-pair bounds, their checks and warnings.

The slow tests run the paper scenarios at full length and real processes over Zenoh."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from agent import bounds
from world import audit, metrics, scenario, simulator
from world.batch import simulate_and_summarize

from .conftest import TEN, TWO, run_formation
from .test_batch import assert_same
from .test_distributed import launch_and_compare

# the paper's [controller] values, as an agent would give them for itself
PAPER_OWN = {"M1": 0.9, "M2": 2.0, "a_max": 2.0, "eta": 1.0, "D": 1.0, "radius": 0.25}

# a mixed team on the paper's ten-agent graph: 3, 6 and 9 large and slow, 4 a quick one with
# a gain of its own; close starts so that pairs of every kind meet within a short run
MIXED = [
    *(f"agents.{a}.{k}={v}" for a in (3, 6, 9)
      for k, v in (("radius", 0.4), ("D", 1.4), ("M1", 0.5), ("M2", 1.2), ("a_max", 1.5))),
    "agents.4.M2=2.6", "agents.4.a_max=3", "agents.4.epsilon=12", "agents.4.eta=1.5",
    "agents.1.radius=0.15", "agents.1.D=0.8",
    *(f"agents.{a}.position=[{2.2 * np.cos(t):.6f}, {2.2 * np.sin(t):.6f}]"
      for a, t in zip(range(1, 11), np.linspace(0, 2 * np.pi, 10, endpoint=False), strict=True)),
    "controller.epsilon=8",
]


def own_everywhere(path, eps: float, extra=()):
    """``path`` with every agent giving the controller's values for itself."""
    n = len(scenario.load(path).ids)
    sets = [f"agents.{a}.{k}={v}" for a in range(1, n + 1)
            for k, v in {**PAPER_OWN, "epsilon": eps}.items()]
    return scenario.load(path, [*extra, *sets])


def test_a_mixed_team_loads_each_agents_own_law_and_pair_distances():
    sc = scenario.load(TEN, MIXED)
    assert sc.heterogeneous
    big, quick, small = sc.control_of(3), sc.control_of(4), sc.control_of(2)
    assert (big.M1, big.M2, big.a_max, big.D, big.epsilon) == (0.5, 1.2, 1.5, 1.4, 8.0)
    assert (quick.M2, quick.a_max, quick.epsilon, quick.eta) == (2.6, 3.0, 12.0, 1.5)
    assert small == sc.control
    dab = sc.safety()
    ix = {a: k for k, a in enumerate(sc.ids)}
    assert dab[ix[3], ix[6]] == 0.8 and dab[ix[3], ix[2]] == 0.65 and dab[ix[1], ix[2]] == 0.4
    assert dab[ix[2], ix[5]] == 0.5  # two agents with no radius of their own: the paper's d
    # each agent's sensor reaches its own D (the scenario sets no sensing.range)
    assert sc.sensing.range_of(3) == 1.4 and sc.sensing.range_of(1) == 0.8
    assert sc.sensing.range_of(2) == 1.0


def test_homogeneous_values_given_per_agent_reproduce_the_paper_bit_for_bit():
    """Quick: the two-agent scene through its encounter (15 s) and the ten-agent one for 6 s,
    both sensing modes, reference and batched engine; the summaries (audit included) equal
    too. (The slow test below runs both at full length.)"""
    for path, eps, extra in ((TWO, 29.0, ["scenario.duration=15"]),
                             (TEN, 5.0, ["scenario.duration=6"])):
        cases = []
        for mode in ("sensor", "beacons"):
            ov = [*extra, f'sensing.mode="{mode}"']
            plain, own = scenario.load(path, ov), own_everywhere(path, eps, ov)
            # values of their own that are all the controller's: the homogeneous team
            assert not own.heterogeneous and own.laws == plain.laws and not own.radii
            cases.append((plain, own, f"{path.stem} {mode}"))
        trajs, sums = simulate_and_summarize([o for _, o, _ in cases])  # one batch a shape
        for (plain, own, name), t, s in zip(cases, trajs, sums, strict=True):
            want = simulator.simulate(plain)
            assert_same(simulator.simulate(own), want, f"{name}: reference")
            assert_same(t, want, f"{name}: batched engine")
            assert s == metrics.summarize(want, plain), name


def test_a_mixed_team_batched_engine_is_bit_identical_to_the_reference():
    variants = [MIXED, [*MIXED, 'sensing.mode="beacons"', "latency.peer.delay=0.02"],
                [*MIXED, 'controller.switch="smooth"', "latency.peer.delay=0.03",
                 "latency.sense.delay=0.02", "latency.seed=3"],
                [*MIXED, "agents.9.epsilon=30", "agents.3.M2=1.4"]]
    scs = [scenario.load(TEN, ["scenario.duration=8", *v]) for v in variants]
    trajs, sums = simulate_and_summarize(scs)
    for k, (sc, t, s) in enumerate(zip(scs, trajs, sums, strict=True)):
        ref = simulator.simulate(sc)
        assert_same(t, ref, f"mixed team, variant {k}")
        assert s == metrics.summarize(ref, sc)
    assert len({t.z[-1].tobytes() for t in trajs}) == len(trajs)
    # the pairs met: some RVF was on, and the big agents' own D made it so
    assert all(t.active.any() for t in trajs)


def test_each_agent_senses_to_its_own_D():
    # agents 1 and 2 alone, 1.2 m apart and at rest: only the one whose D reaches 1.2 m is on
    sc = scenario.load(TWO, ["agents.1.position=[0.6, 0]", "agents.2.position=[-0.6, 0]",
                             "agents.1.D=1.3", "scenario.duration=0.02"])
    traj = simulator.simulate(sc)
    assert traj.active[0, 0].any() and not traj.active[0, 1].any()


def test_the_metrics_count_a_collision_against_each_pairs_own_d_ab():
    # the paper's swap (Section 4.1) passes 0.856 m apart; the radii do not enter the law, so
    # radii 0.45 + 0.45 leave the run as it is and make its closest approach a collision
    plain = scenario.load(TWO)
    big = scenario.load(TWO, ["agents.1.radius=0.45", "agents.2.radius=0.45"])
    tp, tb = simulator.simulate(plain), simulator.simulate(big)
    assert tp.same_as(tb)
    sp, sb = metrics.summarize(tp, plain), metrics.summarize(tb, big)
    assert sp["min_distance"] == sb["min_distance"] and 0.5 < sp["min_distance"] < 0.9
    assert sp["collisions"] == [] and len(sb["collisions"]) == 1
    assert sb["audit"]["verdict"] != sp["audit"]["verdict"]


def test_the_pair_bounds_are_the_papers_for_a_homogeneous_pair():
    p = dict(D=1.0, d=0.5, M1=0.9, M2=2.0)
    t2 = bounds.pair_theorem2(1.0, 1.0, 0.5, 0.9, 0.9, 2.0, 2.0)
    assert t2 == bounds.theorem2(**p) and abs(t2 - 28.59) < 0.005
    for rho in range(1, 10):
        t3 = bounds.pair_theorem3(1.0, 1.0, 0.5, 0.9, 0.9, 2.0, 2.0, rho, 0.5, 5.0, 5.0)
        assert t3 == bounds.theorem3(rho=rho, **p)
    assert abs(bounds.pair_theorem3(1.0, 1.0, 0.5, 0.9, 0.9, 2.0, 2.0, 9, 0.5, 5, 5) - 4.295) \
        < 0.0005


def test_the_pair_bound_of_a_mixed_pair_follows_its_derivation():
    # D_ab = min D = 1.2, d_ab = 0.7, mean M1bar = 0.7, mean M2 = 1.6 (docs/heterogeneous.md)
    k = 4 * 0.7 ** 2 * 1.2 ** 2 / (1.2 ** 2 - 0.7 ** 2) + np.sqrt(2) * 1.2 * 1.6
    got = bounds.pair_theorem2(1.5, 1.2, 0.7, 0.9, 0.5, 2.0, 1.2)
    assert got == pytest.approx(k / 0.49, rel=1e-12)
    assert bounds.pair_theorem2(1.2, 1.5, 0.7, 0.5, 0.9, 1.2, 2.0) == got  # symmetric
    # a larger M2 or M1 on either side needs more
    assert bounds.pair_theorem2(1.5, 1.2, 0.7, 0.9, 0.5, 2.5, 1.2) > got
    assert bounds.pair_theorem2(1.5, 1.2, 0.7, 0.9, 0.6, 2.0, 1.2) > got


@pytest.mark.parametrize("key, value, says", [
    ("radius", "-0.1", "must be a number > 0"),
    ("radius", "0", "must be a number > 0"),
    ("M2", "0", "must be a number > 0"),
    ("M2", "-1", "must be a number > 0"),
    ("M2", "1.5", "2 M1 < M2"),
    ("a_max", "1.5", "must be above 2 M1"),
    ("radius", "0.8", "not below D"),
    ("D", "0.4", "not below D"),
    ("epsilon", "nan", "must be a number > 0"),
])
def test_a_bad_per_agent_value_is_one_line_naming_the_agent_and_key(key, value, says):
    r = run_formation("simulate", TEN, "--set", f"agents.3.{key}={value}")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"agents.3.{key}:" in lines[0] and says in lines[0], lines[0]


def test_a_pair_that_breaks_assumptions_2_and_3_with_its_own_sizes_is_warned_and_audited():
    # agent 3's D = 2.5 reaches its formation neighbours 2 m away (Assumption 2) and agents 3
    # and 5, 2 m apart at the start, are inside both their D once 5 has its own D too
    sc = scenario.load(TEN, ["agents.3.D=2.5", "agents.5.D=2.1", "scenario.duration=1"])
    assert any(w.startswith("Assumption 2:") and "agents 8 and 3" in w for w in sc.warnings)
    assert any(w.startswith("Assumption 3:") and "agents 3 and 5" in w for w in sc.warnings)
    traj = simulator.simulate(sc)
    checks = {b["assumption"] for b in audit.audit(traj, sc, 1.0)["broken"]}
    assert {"assumption2", "assumption3"} <= checks
    r = run_formation("simulate", TEN, "--set", "agents.3.D=2.5", "--set",
                      "scenario.duration=0.5", "--json")
    assert r.returncode == 0 and "Assumption 2:" in r.stderr
    assert "assumption2" in {b["assumption"] for b in json.loads(r.stdout)["audit"]["broken"]}


def test_the_audit_checks_each_pair_against_its_own_bound():
    # epsilon 50 is above every pair's own Theorem 2 bound: no epsilon check broken; agent 5's
    # cut to 1: the pairs with it are not, and the audit names the one that met
    ov = [*(m for m in MIXED if m != "agents.4.epsilon=12"), "scenario.duration=8",
          "controller.epsilon=50"]
    sc = scenario.load(TEN, ov)
    assert not any(w.startswith("Theorem 2") for w in sc.warnings)
    got = {b["assumption"] for b in audit.audit(simulator.simulate(sc), sc, 1.0)["broken"]}
    assert not {"eps_below_theorem2", "eps_below_theorem3"} & got
    low = scenario.load(TEN, [*ov, "agents.5.epsilon=1"])
    assert any(w.startswith("Theorem 2 (per pair): 6 of 45 pairs") for w in low.warnings)
    broken = {b["assumption"]: b["detail"]
              for b in audit.audit(simulator.simulate(low), low, 1.0)["broken"]}
    for check in ("eps_below_theorem2", "eps_below_theorem3"):
        assert broken[check].startswith("agents 4 and 5: (eps_a + eps_b) / 2 = 25.5"), broken


@pytest.mark.slow  # the paper scenarios at full length on three engines
def test_homogeneous_values_per_agent_full_paper_scenarios_every_engine():
    for path, eps in ((TWO, 29.0), (TEN, 5.0)):
        plain = [scenario.load(path, method=m) for m in ("rvf", "rpa")]
        own = [own_everywhere(path, eps, [f'scenario.method="{m}"']) for m in ("rvf", "rpa")]
        trajs, _ = simulate_and_summarize(own)
        for pl, ow, t in zip(plain, own, trajs, strict=True):
            want = simulator.simulate(pl)
            what = f"{pl.name} {pl.control.method}"
            assert_same(simulator.simulate(ow), want, f"{what}: reference")
            assert_same(t, want, f"{what}: batched engine")


@pytest.mark.slow  # real processes over Zenoh
@pytest.mark.parametrize("mode", ["sensor", "beacons"])
def test_lockstep_launch_of_homogeneous_values_per_agent_is_the_papers_run(mode, tmp_path):
    ov = [f'sensing.mode="{mode}"', "scenario.duration=15"]
    n = 10
    sets = [f"agents.{a}.{k}={v}" for a in range(1, n + 1)
            for k, v in {**PAPER_OWN, "epsilon": 5.0}.items()]
    _, ref = launch_and_compare(TEN, [*ov, *sets], tmp_path)
    assert ref.same_as(simulator.simulate(scenario.load(TEN, ov)))


@pytest.mark.slow  # real processes over Zenoh
@pytest.mark.parametrize("mode", ["sensor", "beacons"])
def test_lockstep_launch_of_a_mixed_team_is_the_reference_and_the_batched_engine(mode, tmp_path):
    ov = [*MIXED, f'sensing.mode="{mode}"', "scenario.duration=10", "latency.peer.delay=0.02",
          "latency.seed=4"]
    _, ref = launch_and_compare(TEN, ov, tmp_path)
    (batched,), _ = simulate_and_summarize([scenario.load(TEN, ov)])
    assert_same(batched, ref, "batched engine")
    assert ref.active.any()


def test_formation_bound_config_prints_the_pair_table_and_each_agents_epsilon(formation):
    r = formation("bound", TEN, "--set", "agents.3.radius=0.45", "--set", "agents.3.D=1.5",
                  "--set", "agents.3.M1=0.5", "--set", "agents.3.M2=1.2", "--set",
                  "agents.3.a_max=1.5")
    assert r.returncode == 0, r.stderr
    rows = re.findall(r"^\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)x\s+(yes|NO)"
                      r"\s+(\d+): (.*)$", r.stdout, re.M)
    # two kinds of pair: small-small (the paper's 28.59 against the scenario's 5) and
    # small-large (d_ab = 0.7, D_ab = 1), the tighter one first
    assert [(x[0], x[1], x[6]) for x in rows] == [("0.5", "1", "36"), ("0.7", "1", "9")]
    assert rows[0][2] == "28.59" and rows[0][3] == "5" and rows[0][4] == "0.175"
    want = bounds.pair_theorem2(1.0, 1.0, 0.7, 0.9, 0.5, 2.0, 1.2)
    assert rows[1][2] == f"{want:.4g}" and rows[1][7].startswith("1-3, 2-3, 3-4, 3-5")
    assert "45 of 45 pairs not above their bound" in r.stdout
    assert f"epsilon > {want:.4g} (set 5): agent 3" in r.stdout
    out = json.loads(formation("bound", TEN, "--set", "agents.3.radius=0.45", "--json").stdout)
    assert len(out["pairs"]) == 45 and {p["kept"] for p in out["pairs"]} == {False}
    assert {p["required"] for p in out["pairs"] if 3 not in (p["a"], p["b"])} == {
        bounds.theorem2(1.0, 0.5, 0.9, 2.0)}
    for bad in (["--D", "1"], ["--set", "agents.3.M2=0"]):
        r = formation("bound", TEN, *bad)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr


def _first_scene(path):
    """The first /scene message of a log, decoded by mcap's reader and mcap-protobuf-support."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(path, "rb") as f:
        for schema, _, m in make_reader(f).iter_messages(topics=["/scene"]):
            return DecoderFactory().decoder_for("protobuf", schema)(m.data)
    raise AssertionError("no /scene message")


def test_the_foxglove_scene_draws_each_agents_own_body_d_and_D(tmp_path):
    sets = ["agents.3.radius=0.45", "agents.3.D=1.5", "agents.5.D=1.2"]
    r = run_formation("simulate", TEN, "--set", "scenario.duration=0.05", "--record",
                      tmp_path / "mixed.mcap", *(x for o in sets for x in ("--set", o)))
    assert r.returncode == 0, r.stderr
    by_id = {e.id: e for e in _first_scene(tmp_path / "mixed.mcap").entities}

    def radius_of(line):  # a circle's points about its centre
        pts = np.array([(p.x, p.y) for p in line.points])
        return float(np.hypot(*(pts - pts.mean(axis=0)).T).mean())

    for a, body, D, d in ((3, 0.45, 1.5, 0.9), (5, 0.25, 1.2, 0.5), (1, 0.25, 1.0, 0.5)):
        e = by_id[f"agent/{a}"]
        assert e.cylinders[0].size.x == pytest.approx(2 * body)
        assert radius_of(e.lines[0]) == pytest.approx(D, rel=1e-3)
        assert radius_of(e.lines[1]) == pytest.approx(d, rel=1e-3)
    # (a team without radii keeps the scenario's agent_radius: test_foxglove_scene.py)


HETERO_TEN = TEN.parent / "hetero_ten_agents.toml"
CROSSING = TEN.parent / "hetero_crossing_12.toml"


def test_formation_bound_prints_the_table_of_the_shipped_heterogeneous_scenes(formation):
    for path, kinds in ((HETERO_TEN, [21, 21, 3]), (CROSSING, [15, 36, 15])):
        r = formation("bound", path)
        assert r.returncode == 0, r.stderr
        counts = [int(x) for x in re.findall(r"x\s+yes\s+(\d+):", r.stdout)]
        assert counts == kinds, r.stdout
        assert "every pair above its bound (the smallest margin 1.050x)" in r.stdout


@pytest.mark.slow  # a shipped scene at full length on the reference and the batched engine
@pytest.mark.parametrize("path", [HETERO_TEN, CROSSING], ids=lambda p: p.stem)
def test_the_shipped_heterogeneous_scenes_keep_every_d_ab_and_converge(path):
    sc = scenario.load(path)
    assert sc.heterogeneous and not sc.warnings
    (traj,), (summary,) = simulate_and_summarize([sc])
    assert_same(traj, simulator.simulate(sc), path.stem)
    assert summary["collisions"] == [] and summary["converged"]


@pytest.mark.slow  # real processes over Zenoh
def test_lockstep_launch_of_the_shipped_heterogeneous_scene_is_bit_identical(tmp_path):
    ov = ["scenario.duration=20"]
    _, ref = launch_and_compare(HETERO_TEN, ov, tmp_path)
    (batched,), _ = simulate_and_summarize([scenario.load(HETERO_TEN, ov)])
    assert_same(batched, ref, "batched engine")


@pytest.mark.slow  # a sweep in child processes
def test_a_sweep_varies_per_agent_values_on_the_batched_engine(formation, tmp_path):
    import csv

    r = formation("sweep", HETERO_TEN, "--vary", "agents.3.M2=1.5:2.5:1", "--vary",
                  "agents.4.radius=0.25:0.45:0.2", "--methods", "rvf", "--engine", "batch",
                  "--set", "scenario.duration=3", "--out", tmp_path / "s", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "s" / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4
    for row in rows:
        ov = [f"agents.3.M2={row['agents.3.M2']}", f"agents.4.radius={row['agents.4.radius']}",
              "scenario.duration=3"]
        sc = scenario.load(HETERO_TEN, ov)
        want = metrics.summarize(simulator.simulate(sc), sc)
        assert float(row["min_distance"]) == want["min_distance"], row
        assert json.loads(row["collisions"]) == want["collisions"]
