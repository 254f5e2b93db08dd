"""The tables bench/bench_distributed.py prints: one row per scenario launched, set against the
reference simulator and the message floor measured in the same run, then each row's detail
(memory, threads, CPU per thread, the agent's own work) and the floors themselves."""

from __future__ import annotations

from launch_run import RunResult

FLOOR_PEERS = 6  # the floor is also measured with each agent hearing only this many others


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def print_table(results: list[tuple[RunResult, float]], floors: dict, repeat: int) -> None:
    """One row per scenario: the launch's loop against the simulator and the floor."""
    header = (f"{'scenario':<9} {'N':>3} {'steps':>5} {'loop s':>7} {'steps/s':>7} "
              f"{'RTF':>6} {'ms/step':>8} {'start s':>7} {'CPU ms/step':>12} "
              f"{'us/msg':>6} {'RSS MB':>11} {'sim st/s':>8} {'sim RTF':>7} {'x':>5} "
              f"{'floor':>6} {'of':>5}")
    print(header)
    print(f"{'':<50} {'world+agents':>12} {'':>6} {'mean/max':>11} {'':>8} {'':>7} "
          f"{'slower':>5} {'RTF':>6} {'floor':>5}")
    print("-" * len(header))
    for r, sim in results:
        sps = r.steps / r.loop_s
        rtf = r.duration / r.loop_s
        msgs = r.n * (r.n - 1) + 2 * r.n  # beacon deliveries + senses + commands, per step
        if r.cpu_world_ms is not None:
            cpu = f"{r.cpu_world_ms:.1f}+{r.cpu_agents_ms:.1f}"
            per_msg = f"{1000 * (r.cpu_world_ms + r.cpu_agents_ms) / msgs:.0f}"
        else:
            cpu, per_msg = "-", "-"
        flag = "*" if r.foreign_share > 0.1 else " "
        print(f"{r.label + flag:<9} {r.n:>3} {r.steps:>5} {r.loop_s:>7.2f} {sps:>7.0f} "
              f"{rtf:>6.2f} {1000 * r.loop_s / r.steps:>8.2f} "
              f"{r.launch_s - r.loop_s:>7.1f} {cpu:>12} {per_msg:>6} "
              f"{r.rss_mean_mb:>5.1f}/{r.rss_max_mb:<5.1f} {r.steps / sim:>8.0f} "
              f"{r.duration / sim:>7.1f} {r.loop_s / sim:>5.0f} "
              + (f"{floors[r.n]['rtf']:>6.2f} {100 * rtf / floors[r.n]['rtf']:>4.0f}%"
                 if isinstance(floors.get(r.n), dict) else f"{'-':>6} {'-':>5}"))
    print()
    print("RTF: real-time factor, simulated seconds per wall-clock second of the stepping loop.")
    print("start s: launch wall time minus loop wall time (start-up and shutdown).")
    print("CPU ms/step: CPU time of the world and of all agents together per step, over the "
          "loop.")
    print("us/msg: that CPU divided by the messages delivered per step, N(N-1) beacons + N "
          "senses + N commands.")
    print("RSS: peak VmRSS per agent process (sampled every 0.1 s), mean/max.")
    print("sim: the reference simulator on the same scenario (one process, no messages); "
          "x slower: loop time / simulator time.")
    print("floor: the same messages per step between N + 1 processes with nothing else "
          "(bench/message_floor.py), the fastest of the repeats; of floor: RTF / floor RTF.")
    print("*: other processes used more than 0.1 cores during that launch; the row is "
          "disturbed.")
    print(f"Each row is the fastest of {repeat} launches; the simulator is the best of 3.")
    if any(r.cpu_recorder_ms is not None for r, _ in results):
        print("Launches run without the MCAP recorder (--no-record), except paper_10r, which "
              "records (one more process that receives every message).")
    else:
        print("Launches run without the MCAP recorder (--no-record).")


def print_details(results: list[tuple[RunResult, float]]) -> None:
    """Each row's memory, threads, CPU per thread and the agent's own Python work."""
    for r, _ in results:
        print(f"{r.label}: best of {r.tries} launches (probe {r.probe_ms:.0f} ms); world "
              f"peak RSS {r.world_rss_mb:.1f} MB; agent VmHWM max "
              f"{r.hwm_max_mb:.1f} MB; {r.threads} threads per agent process; launcher CPU "
              f"{_fmt(r.cpu_launcher_ms)} ms/step; "
              + ("" if r.cpu_recorder_ms is None else
                 f"recorder CPU {r.cpu_recorder_ms:.2f} ms/step; ")
              + f"CPU fitted over {r.marks} progress "
              f"reports; CPU of every process of the launch {r.cpu_total_s:.1f} s (start-up "
              f"included) in {r.launch_s:.1f} s; other processes used "
              f"{r.foreign_share:.2f} cores meanwhile")
        if r.switches is not None:
            print(f"  context switches per step (every thread of the world and the agents): "
                  f"{r.switches:.0f}, {r.switches / r.n:.0f} per agent")
        for kind, count in (("agent", r.n), ("world", 1)):
            rows = sorted(((name, v) for (k, name), v in r.per_thread.items() if k == kind),
                          key=lambda x: -x[1][0])
            rows = [(name, v) for name, v in rows if v[0] >= 0.005 * count]
            if rows:
                print(f"  {kind} threads, per {kind}-step (CPU ms, kernel part, switches): "
                      + "; ".join(f"{name} {v[0] / count:.3f} ({v[1] / count:.3f}) "
                                  f"{v[2] / count:.1f}" for name, v in rows))
        if isinstance(r.agent_work_us, float) and r.cpu_agents_ms:
            share = 100 * r.agent_work_us * r.n / (1000 * r.cpu_agents_ms)
            print(f"  the agent's own Python work (in-process, no Zenoh): "
                  f"{r.agent_work_us:.0f} us per agent-step = {share:.0f}% of the agents' "
                  f"measured CPU per step")
        else:
            print(f"  the agent's own Python work: {r.agent_work_us}")


def print_floors(floors: dict, floors_few: dict) -> None:
    """The floor of every N launched (and with each agent hearing only a few others)."""
    for n, f in sorted(floors.items()):
        if isinstance(f, dict):
            print(f"floor N = {n}: {f['steps']} steps, RTF of each repeat "
                  + ", ".join(f"{x:.2f}" for x in f["all_rtf"])
                  + f"; CPU per step of the fastest: world {f['world_cpu_ms']:.2f} ms, agents "
                  f"{f['agents_cpu_ms']:.2f} ms")
        else:
            print(f"floor N = {n}: {f}")
        few = floors_few.get(n)
        if isinstance(few, dict):
            print(f"  if each agent heard only {few['peers']} others: RTF {few['rtf']:.2f}; CPU "
                  f"per step: world {few['world_cpu_ms']:.2f} ms, agents "
                  f"{few['agents_cpu_ms']:.2f} ms")
        elif few is not None:
            print(f"  if each agent heard only {FLOOR_PEERS} others: {few}")
