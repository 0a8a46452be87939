"""Campaigns in simulated time: the real-time factor of a campaign, against the bare model in the same run.

    loaderhil bench campaign [--json] [--campaign shift_quality] [-k TEXT] [--end-to-end] [--interpreted-peer]

(a) every case of the campaign (default: the shipped ``shift_quality``) the way ``loaderhil test``
runs it in simulated time, without pytest: :meth:`gateway.campaign.runner.SimTarget.run_case` (the
gateway, the ECM emulator and the TC1 requester in lock-step, the C model with its KPI accumulator)
and the verdicts (:func:`gateway.campaign.expect.judge`, the campaign's own baseline); one process,
one thread;
(b) the bare baseline: the same model (``Model(kpi=True)``) stepping the same number of steps in C
(``Model.run``), no gateway, no bus, no emulator.  Each case's (b) runs right after its (a), so both
see the same machine.

``rtf_cpu`` = simulated seconds / CPU seconds of this thread (``time.thread_time``: what one core does
for the run, whatever else the machine runs; the issue 11 goal is 100); ``rtf_wall`` the same per
wall-clock second (lower on a loaded machine); ``cost_vs_bare_model`` = CPU(a) / CPU(b), the bench's
cost in bare model steps, the figure that carries over between machines and loads.  ``--end-to-end``
also runs ``loaderhil test CAMPAIGN`` (all its cases) in a child process (pytest, imports, start-up)
and reports its CPU time (user + sys) and wall time.  ``native`` says whether the gateway's hot path ran
compiled (:mod:`gateway.native`) and why not if not; ``--interpreted-peer`` then also runs this bench in a
child with ``LOADERHIL_NATIVE=0`` (the same sources interpreted), right after, and reports the child's
figures and ``speedup_vs_interpreted`` (its CPU per simulated second / this run's).
"""
from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time
from typing import Any

GOAL_RTF = 100.0


def add_arguments(parser) -> None:
    parser.add_argument("--campaign", default="shift_quality",
                        help="a campaign file or shipped name (default shift_quality)")
    parser.add_argument("-k", dest="keyword", default=None, metavar="TEXT", help="only cases whose name contains TEXT")
    parser.add_argument("--end-to-end", action="store_true",
                        help="also time `loaderhil test CAMPAIGN` (pytest, start-up) in a child process")
    parser.add_argument("--interpreted-peer", action="store_true",
                        help="also run this bench with the hot path interpreted (LOADERHIL_NATIVE=0) in a child")


def run(args) -> dict[str, Any]:
    import numpy as np  # noqa: PLC0415 - keeps `loaderhil bench` start-up light

    from gateway import native  # noqa: PLC0415
    from gateway.campaign import resolve_campaign  # noqa: PLC0415
    from gateway.campaign.baseline import compare, load_baseline  # noqa: PLC0415
    from gateway.campaign.expect import judge  # noqa: PLC0415
    from gateway.campaign.runner import SimTarget  # noqa: PLC0415
    from gateway.campaign.schema import check_against_mapping, load_campaign  # noqa: PLC0415
    from gateway.mapping import load_mapping  # noqa: PLC0415
    from powertrain.model import Model  # noqa: PLC0415
    from powertrain.params import load_params  # noqa: PLC0415
    from powertrain.signals import INPUTS  # noqa: PLC0415

    path = resolve_campaign(args.campaign)
    camp = load_campaign(path)
    mapping = load_mapping()
    check_against_mapping(camp, mapping)
    cases = [c for c in camp.cases if not args.keyword or args.keyword in c.name]
    base = load_baseline(camp.baseline) if camp.baseline is not None and camp.baseline.is_file() else None
    tgt = SimTarget(camp, mapping=mapping)
    bare = Model(load_params(camp.params), 1.0 / camp.rate_hz, kpi=True)
    tgt.run_case(cases[0])                    # warm-up: the model build, the codec, first-call costs
    sim_s = cpu_a = wall_a = cpu_b = 0.0
    steps = full = polls = frames = 0
    failed: list[str] = []
    for case in cases:
        c0, w0 = time.thread_time(), time.perf_counter()
        res = tgt.run_case(case)
        checks = judge(case, res, mapping)
        if base is not None:
            checks += compare(base, camp, case, res)
        c1, w1 = time.thread_time(), time.perf_counter()
        cpu_a += c1 - c0
        wall_a += w1 - w0
        n = int(round(case.duration_s * camp.rate_hz))
        u = np.zeros((n, len(INPUTS)))
        bare.reset()
        c2 = time.thread_time()
        bare.run(u)
        cpu_b += time.thread_time() - c2
        sim_s += case.duration_s
        eng = res.summary.get("engine", {})
        steps += eng.get("steps", 0)
        full += eng.get("full_cycles", 0)
        polls += eng.get("peer_polls", 0)
        sm = res.summary               # on the bus: the gateway's frames, the ECM's, the bench's TC1
        frames += sm.get("tx", {}).get("sent", 0) + sm.get("rx", {}).get("frames", 0) + sm.get("tc1_sent", 0)
        if any(c.evaluated and not c.passed for c in checks):
            failed.append(case.name)
    out: dict[str, Any] = {
        "campaign": str(path), "cases": len(cases), "simulated_s": round(sim_s, 3),
        "cpu_s": round(cpu_a, 3), "wall_s": round(wall_a, 3),
        "rtf_cpu": round(sim_s / cpu_a, 1), "rtf_wall": round(sim_s / wall_a, 1),
        "bare_model_cpu_s": round(cpu_b, 3), "bare_model_rtf_cpu": round(sim_s / cpu_b, 1) if cpu_b else None,
        "cost_vs_bare_model": round(cpu_a / cpu_b, 1) if cpu_b else None,
        "us_per_step": round(cpu_a / max(1, steps) * 1e6, 2),
        "full_cycle_fraction": round(full / max(1, steps), 3), "peer_polls_per_step": round(polls / max(1, steps), 3),
        "frames_per_simulated_s": round(frames / sim_s, 1) if sim_s else 0.0,
        "failed_cases": failed, "goal_rtf_cpu": GOAL_RTF, "native": native.status().as_dict(),
    }
    if args.end_to_end:                       # the whole campaign (pytest's -k is another syntax)
        out.update(_end_to_end(str(path), sum(c.duration_s for c in camp.cases)))
    if args.interpreted_peer:
        out.update(_interpreted_peer(str(path), args.keyword, out))
    out["failed_goals"] = ([] if out["rtf_cpu"] >= GOAL_RTF else [f"rtf_cpu {out['rtf_cpu']}x >= {GOAL_RTF:g}x"]) + \
        ([f"every case passes ({len(failed)} failed: {', '.join(failed[:3])})"] if failed else [])
    out["ok"] = not out["failed_goals"]
    return out


def _interpreted_peer(path: str, keyword: str | None, mine: dict[str, Any]) -> dict[str, Any]:
    """This bench again in a child, its hot path interpreted; its figures and the ratio to ours."""
    argv = [sys.executable, "-m", "gateway.cli", "bench", "campaign", "--json", "--campaign", path,
            *(["-k", keyword] if keyword else [])]
    proc = subprocess.run(argv, capture_output=True, text=True, env={**os.environ, "LOADERHIL_NATIVE": "0"})
    try:
        peer = json.loads(proc.stdout)
    except ValueError:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return {"interpreted_error": f"exit {proc.returncode}: {tail}"}
    out: dict[str, Any] = {f"interpreted_{k}": peer[k] for k in ("rtf_cpu", "cost_vs_bare_model", "bare_model_rtf_cpu",
                                                                  "us_per_step")}
    out["interpreted_native"] = peer.get("native")
    if peer.get("cpu_s") and mine.get("cpu_s") and peer.get("simulated_s"):
        per_s_peer = peer["cpu_s"] / peer["simulated_s"]
        out["speedup_vs_interpreted"] = round(per_s_peer / (mine["cpu_s"] / mine["simulated_s"]), 2)
    return out


def _end_to_end(path: str, sim_s: float) -> dict[str, Any]:
    argv = [sys.executable, "-m", "gateway.cli", "test", path, "-q", "-p", "no:cacheprovider"]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    w0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True)
    wall = time.perf_counter() - w0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    out: dict[str, Any] = {"end_to_end_exit": proc.returncode, "end_to_end_cpu_s": round(cpu, 3),
                           "end_to_end_wall_s": round(wall, 3)}
    out["end_to_end_rtf_cpu"] = round(sim_s / cpu, 1)
    out["end_to_end_rtf_wall"] = round(sim_s / wall, 1)
    return out
