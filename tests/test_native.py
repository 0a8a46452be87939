"""The compiled hot path (gateway.native, gateway.nativebuild): served only when built from the sources as
they are, never half of it, switched off by ``LOADERHIL_NATIVE=0``, and bit for bit the interpreted
source's results (the source is the oracle: every frame, event, trace sample, KPI and summary of shipped
campaign cases, compiled in this process against interpreted in a child)."""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from gateway import native
from gateway.native import BUILD_DIR, MANIFEST, MODULES, module_path, probe

REPO = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent

#: shipped cases for the oracle: shifts at full and half pedal, a reversal, sensor faults toward the
#: emulator (its reaction), the gateway's own fail-safe (watchdog)
ORACLE_CASES = {
    "shift_quality": ["1F->2F full pedal", "2F->1F half pedal", "1F->1R full pedal"],
    "sensor_faults": ["output shaft speed freeze", "engine speed drop"],
    "watchdog": ["ECM silent 1 s: hold, release, recovery", "gateway silent 600 ms: the ECM goes to neutral"],
}


def _child(code: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=TESTS,
                          env={**os.environ, **env}, timeout=600)


def _copy_sources(root: Path) -> None:
    for name in MODULES:
        dst = module_path(name, root)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(module_path(name), dst)


@pytest.fixture(scope="module")
def built():
    st = native.status()
    if os.environ.get(native.ENV, "").strip().lower() in ("0", "off", "false", "no"):
        pytest.skip(f"{native.ENV}={os.environ[native.ENV]}: the interpreted source is under test")
    assert st.active, f"the compiled hot path is not in use: {st.reason} (make venv builds it)"
    return st


def test_the_hot_path_is_served_compiled(built):
    import importlib  # noqa: PLC0415

    for name in MODULES:
        importlib.import_module(name)
    assert native.loaded_compiled() == list(MODULES)
    import gateway.loop  # noqa: PLC0415

    assert Path(gateway.loop.__file__).is_relative_to(BUILD_DIR)
    assert built.as_dict() == {"active": True, "reason": "compiled (mypyc)", "modules": len(MODULES)}


def test_off_serves_every_module_from_its_source():
    r = _child("import importlib, gateway.native as n\n"
               f"mods = {list(MODULES)!r}\n"
               "files = [importlib.import_module(m).__file__ for m in mods]\n"
               "print(n.status().reason); print(all(f.endswith('.py') for f in files), n.loaded_compiled())",
               LOADERHIL_NATIVE="0")
    assert r.returncode == 0, r.stderr
    assert r.stdout.split("\n")[:2] == ["off (LOADERHIL_NATIVE=0)", "True []"]
    for word in ("off", "OFF", "false", "no"):
        assert not probe(env=word).active


def test_a_changed_source_is_never_served_compiled(built, tmp_path):
    _copy_sources(tmp_path)
    assert probe(root=tmp_path).active              # the same sources elsewhere: the same build
    p = module_path("gateway.tx", tmp_path)
    p.write_text(p.read_text() + "\n# an edit after the build\n")
    st = probe(root=tmp_path)
    assert not st.active and st.files == {}
    assert st.reason == "stale: gateway/tx.py changed since the build (rebuild: make venv)"


def test_a_stale_build_leaves_the_whole_group_to_the_source(built, tmp_path):
    """Run from a copy of the package whose one module changed: every module of the group is the source's."""
    pkg = tmp_path / "gateway"
    shutil.copytree(REPO / "gateway", pkg, ignore=shutil.ignore_patterns("__pycache__", "_native"))
    shutil.copytree(BUILD_DIR, pkg / "_native")
    (pkg / "memo.py").write_text((pkg / "memo.py").read_text() + "\n# edited\n")
    r = subprocess.run([sys.executable, "-c",
                        "import importlib, gateway, gateway.native as n\n"
                        f"[importlib.import_module(m) for m in {list(MODULES)!r}]\n"
                        "print(gateway.__file__); print(n.status().reason); print(n.loaded_compiled())"],
                       capture_output=True, text=True, cwd=tmp_path, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(tmp_path)})
    assert r.returncode == 0, r.stderr
    file, reason, loaded = r.stdout.splitlines()[:3]
    assert Path(file).parent == pkg
    assert reason == "stale: gateway/memo.py changed since the build (rebuild: make venv)"
    assert loaded == "[]"


def test_what_the_manifest_does_not_vouch_for_is_refused(built, tmp_path):
    assert probe(build_dir=tmp_path).reason.startswith("not built (make venv compiles it")
    man = json.loads((BUILD_DIR / MANIFEST).read_text())
    d = tmp_path / "b"
    shutil.copytree(BUILD_DIR, d)
    (d / MANIFEST).write_text("{not json")
    assert probe(build_dir=d).reason.startswith("unreadable manifest")
    for key, value, says in (("cache_tag", "cpython-39", "built for another Python"),
                             ("modules", ["gateway.bus"], "built for another module list"),
                             ("sources", {**man["sources"], "gateway.rx": "0" * 64},
                              "stale: gateway/rx.py changed since the build")):
        (d / MANIFEST).write_text(json.dumps({**man, key: value}))
        st = probe(build_dir=d)
        assert not st.active and st.reason.startswith(says), (key, st.reason)
    (d / MANIFEST).write_text(json.dumps(man))
    assert probe(build_dir=d).active
    next(d.rglob("tx.*.so")).unlink()
    assert probe(build_dir=d).reason.startswith("incomplete build")


def test_nativebuild_says_a_current_build_is_current(built):
    r = subprocess.run([sys.executable, "-m", "gateway.nativebuild"], capture_output=True, text=True, cwd=REPO,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"loaderhil: the compiled hot path is current ({len(MODULES)} modules)"


# ------------------------------------------------------------------------------------------------
def _digests(cases: dict[str, list[str]]) -> dict[str, dict[str, str]]:
    """Per case: SHA-256 of its frames, events, trace, KPIs and summary (everything a verdict reads)."""
    import numpy as np  # noqa: PLC0415

    from gateway.campaign import resolve_campaign  # noqa: PLC0415
    from gateway.campaign.runner import SimTarget  # noqa: PLC0415
    from gateway.campaign.schema import load_campaign  # noqa: PLC0415
    from gateway.mapping import load_mapping  # noqa: PLC0415

    def h(obj) -> str:
        return hashlib.sha256(repr(obj).encode()).hexdigest()[:16]

    mapping = load_mapping()
    out: dict[str, dict[str, str]] = {}
    for camp_name, names in cases.items():
        camp = load_campaign(resolve_campaign(camp_name))
        tgt = SimTarget(camp, mapping=mapping, record=False)
        by_name = {c.name: c for c in camp.cases}
        for name in names:
            res = tgt.run_case(by_name[name])
            s = dict(res.summary)
            for key in ("realtime", "cpu", "wall_s", "rt_report"):     # the host's, not the run's
                s.pop(key, None)
            out[f"{camp_name}: {name}"] = {
                "frames": h(res.frames), "events": h(res.events), "n_frames": str(len(res.frames)),
                "trace": h((np.asarray(res.t_s).tobytes(), {k: np.asarray(v).tobytes() for k, v in res.trace.items()})),
                "kpi": h(res.kpi), "summary": h(json.dumps(s, sort_keys=True, default=repr)),
            }
    return out


def test_compiled_and_interpreted_campaign_cases_agree_bit_for_bit(built):
    mine = _digests(ORACLE_CASES)
    r = _child("import json, test_native\n"
               f"print(json.dumps(test_native._digests({ORACLE_CASES!r})))", LOADERHIL_NATIVE="0")
    assert r.returncode == 0, r.stderr[-2000:]
    theirs = json.loads(r.stdout.strip().splitlines()[-1])
    assert sorted(mine) == sorted(theirs) and len(mine) == 7
    for case in mine:
        assert int(mine[case]["n_frames"]) > 1000, case
        for key in mine[case]:
            assert mine[case][key] == theirs[case][key], f"{case}: {key} differs, compiled vs interpreted"
