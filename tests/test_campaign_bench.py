"""``loaderhil bench campaign``: the real-time factor against the bare model, measured in the same run
(its values depend on the machine: only their shape and consistency are checked, never a duration)."""
from __future__ import annotations

import json

from gateway.cli import main


def test_bench_campaign_reports_ratios(capsys):
    rc = main(["bench", "campaign", "--json", "-k", "1F->2F full"])
    out = json.loads(capsys.readouterr().out)
    assert rc == (0 if out["ok"] else 1)
    assert out["cases"] == 1 and out["simulated_s"] == 6.5 and out["failed_cases"] == []
    assert abs(out["rtf_cpu"] - out["simulated_s"] / out["cpu_s"]) < 0.02 * out["rtf_cpu"]   # cpu_s is rounded
    assert out["cost_vs_bare_model"] > 1 and out["bare_model_rtf_cpu"] > out["rtf_cpu"]
    assert 0 < out["full_cycle_fraction"] < 1 and out["frames_per_simulated_s"] > 100
    assert out["goal_rtf_cpu"] == 100.0
    assert out["ok"] == (not out["failed_goals"]) and all(">=" in g for g in out["failed_goals"])


def test_bench_campaign_says_which_build_ran_and_compares_with_the_interpreted_peer(capsys):
    """``native`` names the build (gateway.native); ``--interpreted-peer`` runs the same bench with the hot path
    interpreted in a child and reports its figures and the ratio (a ratio, not a duration: nothing is asserted
    about its size)."""
    from gateway import native

    rc = main(["bench", "campaign", "--json", "-k", "1F->2F full", "--interpreted-peer"])
    out = json.loads(capsys.readouterr().out)
    assert rc == (0 if out["ok"] else 1)
    assert out["native"] == native.status().as_dict()
    assert out["interpreted_native"] == {"active": False, "reason": "off (LOADERHIL_NATIVE=0)", "modules": 0}
    assert out["interpreted_rtf_cpu"] > 0 and out["interpreted_cost_vs_bare_model"] > 1
    per_s = out["cpu_s"] / out["simulated_s"]
    assert out["speedup_vs_interpreted"] > 0 and abs(out["speedup_vs_interpreted"] * per_s * out["interpreted_rtf_cpu"]
                                                     - 1) < 0.05
