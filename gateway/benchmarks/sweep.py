"""Sweep throughput: points/s with 1 and 2 local workers, and on a local 2-CPU Ray cluster; a big sweep's memory.

``loaderhil bench sweep [--json]``.  The sweep is a Latin hypercube over the vehicle mass and the engine inertia
on ``--scenario`` (default ``reversal_run1``, 30 s at 1 ms): each point is one C-core run of the scenario with
the KPI accumulator, the real task of ``loaderhil sweep``.

* ``local_1_points_per_s`` / ``local_2_points_per_s``: ``--points`` points each, fresh result files, the two
  interleaved ``--repeats`` times (best of each; the machine is shared); ``speedup_2_vs_1`` their ratio, goal
  >= 1.8 (``speedup_2_vs_1_paired``: each repeat's pair).  No Ray cluster is up while they run (its idle daemons take a
  few percent of a core, which two busy workers pay and one does not);
* ``ray_2_points_per_s``: the same on a local Ray cluster of 2 CPUs (``--no-ray`` skips it), started after the
  local measurements, after one warm-up point (the workers' imports), interleaved with 1 local worker again
  (``local_1_with_ray_up_all``); ``ray_speedup_vs_local_1`` (against those) goal >= 1.6; Ray's overhead:
  ``ray_start_s`` (the cluster) and ``ray_overhead_per_point_ms`` (its time per point beyond the local
  2-worker engine's);
* ``parallelism_1/2``: worker CPU seconds per wall second of each run (the cores the points got: 2 workers on
  an idle 2-core machine get close to 2); ``worker_cpu_per_point_ms`` / ``parent_cpu_per_point_ms``: the CPU
  a point costs in its worker and in this process (dispatch, result, writing); ``speedup_ceiling_idle`` =
  2 w / (w + p), what two workers can reach when nothing else runs (the parent shares the two cores);
* ``--big N``: an N-point sweep (2 local workers) timed end to end with the peak memory of the whole process
  tree (this process, the forkserver and the workers: the sum of their resident sets, sampled every 0.2 s) and
  of this process alone (``VmHWM``).

The control: before each repeat, one and then two pure CPU-bound loops run for 2 s (``control_cores_1_2``: the
cores each pair got); ``control_speedup`` is what two independent processes gained over one on the machine as it
was, and ``speedup_vs_control`` the sweep's speedup over that (1.0: the sweep scaled as well as the machine let
anything scale).  ``loadavg_1min`` is the load the machine had (other users' runs lower the speedups).
"""
from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path

GOAL_LOCAL = 1.8
GOAL_RAY = 1.6


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", default="reversal_run1", help="the case of every point (default reversal_run1)")
    parser.add_argument("--points", type=int, default=64,
                        help="points per throughput measurement (default 64: about 3 s for one worker, so that the "
                             "last point's tail and a passing burst of other load are a few percent of a run)")
    parser.add_argument("--repeats", type=int, default=5,
                        help="interleaved repeats of 1 and 2 workers, best of each (default 5: on this shared "
                             "2-core machine single repeats of one worker spread by 20 %%)")
    parser.add_argument("--no-ray", action="store_true", help="skip the Ray measurement")
    parser.add_argument("--big", type=int, default=0, metavar="N", help="also run an N-point sweep for memory")


def _spec(scenario: str, samples: int, seed: int):
    from gateway.sweep.spec import parse_spec  # noqa: PLC0415 - keeps `loaderhil bench` start-up light

    return parse_spec({
        "sweep": {"name": f"bench_{samples}_{seed}", "method": "lhs", "samples": samples, "seed": seed},
        "parameter": [{"key": "vehicle.mass_kg", "distribution": "uniform", "low": 26000.0, "high": 34000.0},
                      {"key": "engine.inertia_kgm2", "distribution": "uniform", "low": 3.0, "high": 5.0}],
        "case": [{"scenario": scenario}]}, "<bench>")


def _busy(seconds: float) -> float:
    """A pure CPU-bound loop for ``seconds`` of wall time; -> the CPU time it got."""
    t0, c0 = time.perf_counter(), time.process_time()
    x = 0
    while time.perf_counter() - t0 < seconds:
        x += 1
    return time.process_time() - c0


def _control(seconds: float = 2.0) -> tuple[float, float]:
    """The cores the machine gives right now to 1 and to 2 independent CPU-bound processes (the control)."""
    import concurrent.futures as cf  # noqa: PLC0415 - only here
    import multiprocessing  # noqa: PLC0415 - only here

    ctx = multiprocessing.get_context("forkserver")
    with cf.ProcessPoolExecutor(max_workers=2, mp_context=ctx) as pool:
        one = pool.submit(_busy, seconds).result() / seconds
        two = sum(f.result() for f in [pool.submit(_busy, seconds) for _ in range(2)]) / seconds
    return one, two


def _tree_rss_kb(root: int) -> int:
    """Sum of VmRSS of ``root`` and all its descendants (Linux /proc)."""
    parent: dict[int, int] = {}
    rss: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/status") as fh:
                fields = dict(line.split(":", 1) for line in fh if ":" in line)
            parent[int(d)] = int(fields["PPid"])
            rss[int(d)] = int(fields.get("VmRSS", "0 kB").split()[0])
        except (OSError, KeyError, ValueError):
            continue
    keep, total = {root}, 0
    changed = True
    while changed:
        changed = False
        for pid, pp in parent.items():
            if pp in keep and pid not in keep:
                keep.add(pid)
                changed = True
    for pid in keep:
        total += rss.get(pid, 0)
    return total


def _hwm_kb() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    return 0


def _run(spec, out: Path, engine: str, workers: int):
    from gateway.sweep.runner import run_sweep  # noqa: PLC0415 - keeps `loaderhil bench` start-up light

    res = run_sweep(spec, out, engine=engine, workers=workers, fresh=True, progress=False)
    if res.failed:
        raise RuntimeError(f"bench sweep: {res.failed} points failed: {res.errors[:1]}")
    return res


def _rate(spec, out: Path, engine: str, workers: int) -> tuple[float, float]:
    res = _run(spec, out, engine, workers)
    return res.points_per_s, res.engine_start_s


def run(args) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="loaderhil-bench-sweep-"))
    out: dict = {"scenario": args.scenario, "points": args.points, "cpus": os.cpu_count()}
    load0 = os.getloadavg()[0]
    runs1, runs2, runs_ray, runs1_ray = [], [], [], []
    controls = []
    # 1. the local engine, 1 and 2 workers interleaved (the load changes under us), with no Ray cluster up: an
    # idle Ray cluster's daemons (raylet, GCS, dashboard agent) take a few percent of a core, which two busy
    # workers pay and one does not (docs/benchmarks.md: 1.76x in a run with the cluster up, 1.93x in one without)
    for rep in range(int(args.repeats)):
        spec = _spec(args.scenario, args.points, rep)
        controls.append(_control())
        runs1.append(_run(spec, tmp / f"l1_{rep}.csv", "local", 1))
        runs2.append(_run(spec, tmp / f"l2_{rep}.csv", "local", 2))
    # 2. Ray on a local 2-CPU cluster, interleaved with 1 local worker again (the same conditions: the cluster up)
    if not args.no_ray:
        from gateway.sweep.engines import RayEngine  # noqa: PLC0415 - optional dependency

        ray_eng = RayEngine(workers=2)
        t0 = time.perf_counter()
        ray_eng.start()
        out["ray_start_s"] = round(time.perf_counter() - t0, 2)
        try:
            _run(_spec(args.scenario, 2, 99), tmp / "warm.csv", "ray", 2)          # the Ray workers' imports
            for rep in range(int(args.repeats)):
                spec = _spec(args.scenario, args.points, rep)
                runs1_ray.append(_run(spec, tmp / f"rl1_{rep}.csv", "local", 1))
                runs_ray.append(_run(spec, tmp / f"r_{rep}.csv", "ray", 2))
        finally:
            ray_eng.close()
    r1 = [r.points_per_s for r in runs1]
    r2 = [r.points_per_s for r in runs2]
    w_cpu = min(r.worker_cpu_s / r.ran for r in runs1 + runs2)
    p_cpu = min(r.parent_cpu_s / r.ran for r in runs2)
    out.update(local_1_points_per_s=round(max(r1), 3), local_2_points_per_s=round(max(r2), 3),
               local_1_all=[round(x, 3) for x in r1], local_2_all=[round(x, 3) for x in r2],
               parallelism_1=[round(r.parallelism, 3) for r in runs1],
               parallelism_2=[round(r.parallelism, 3) for r in runs2],
               worker_cpu_per_point_ms=round(1e3 * w_cpu, 2), parent_cpu_per_point_ms=round(1e3 * p_cpu, 2),
               # on an idle 2-core machine the parent's share of a core is all the 2 workers lose
               speedup_ceiling_idle=round(2 * w_cpu / (w_cpu + p_cpu), 3),
               speedup_2_vs_1=round(max(r2) / max(r1), 3), goal_local=GOAL_LOCAL,
               # each repeat's 2-worker rate over the 1-worker rate measured right before it
               speedup_2_vs_1_paired=[round(b / a, 3) for a, b in zip(r1, r2)],
               control_cores_1_2=[[round(a, 3), round(b, 3)] for a, b in controls])
    # what 2 busy loops got over what 1 got, in the same minutes: the speedup the machine allowed
    allowed = max(b for _a, b in controls) / max(a for a, _b in controls)
    out["control_speedup"] = round(allowed, 3)
    out["speedup_vs_control"] = round(out["speedup_2_vs_1"] / allowed, 3)
    ok = out["speedup_2_vs_1"] >= GOAL_LOCAL
    if runs_ray:
        rr = [r.points_per_s for r in runs_ray]
        rl = [r.points_per_s for r in runs1_ray]
        pr_cpu = min(r.parent_cpu_s / r.ran for r in runs_ray)
        out.update(ray_2_points_per_s=round(max(rr), 3), ray_all=[round(x, 3) for x in rr],
                   local_1_with_ray_up_all=[round(x, 3) for x in rl],
                   parallelism_ray=[round(r.parallelism, 3) for r in runs_ray],
                   ray_parent_cpu_per_point_ms=round(1e3 * pr_cpu, 2),
                   ray_speedup_vs_local_1=round(max(rr) / max(rl), 3), goal_ray=GOAL_RAY,
                   ray_overhead_per_point_ms=round(1e3 * (2 / max(rr) - 2 / max(r2)), 2))
        ok = ok and out["ray_speedup_vs_local_1"] >= GOAL_RAY
    if args.big:
        peak = [0]
        stop = threading.Event()

        def sample():
            while not stop.wait(0.2):
                peak[0] = max(peak[0], _tree_rss_kb(os.getpid()))

        th = threading.Thread(target=sample, daemon=True)
        th.start()
        t0 = time.perf_counter()
        rate, _ = _rate(_spec(args.scenario, args.big, 7), tmp / "big.parquet", "local", 2)
        wall = time.perf_counter() - t0
        stop.set()
        th.join()
        out.update(big_points=args.big, big_wall_s=round(wall, 1), big_points_per_s=round(rate, 3),
                   big_peak_tree_rss_mib=round(peak[0] / 1024, 1), big_parent_hwm_mib=round(_hwm_kb() / 1024, 1))
    out["loadavg_1min_start"] = round(load0, 2)
    out["loadavg_1min_end"] = round(os.getloadavg()[0], 2)
    out["ok"] = ok
    out["failed_goals"] = ([] if out["speedup_2_vs_1"] >= GOAL_LOCAL
                           else [f"2 local workers {out['speedup_2_vs_1']}x the points/s of 1 >= {GOAL_LOCAL}x"])
    if "ray_speedup_vs_local_1" in out and out["ray_speedup_vs_local_1"] < GOAL_RAY:
        out["failed_goals"].append(f"Ray on 2 CPUs {out['ray_speedup_vs_local_1']}x >= {GOAL_RAY}x")
    return out
