"""The guest runs the same compiled hot path as the host (gateway.native): the vcan suite's gateway and
emulator processes are the compiled build, not silently the interpreted one (the guest chroots into the
host's filesystem, so it is the same build; its CPU model must run the host compiler's code)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from gateway.native import MODULES

pytestmark = pytest.mark.vcan


def test_the_guest_serves_the_compiled_hot_path():
    code = ("import importlib, json, gateway.native as n\n"
            f"[importlib.import_module(m) for m in {list(MODULES)!r}]\n"
            "print(json.dumps([n.status().as_dict(), n.loaded_compiled()]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    st, loaded = json.loads(r.stdout.strip().splitlines()[-1])
    assert st == {"active": True, "reason": "compiled (mypyc)", "modules": len(MODULES)}, st
    assert loaded == list(MODULES)
