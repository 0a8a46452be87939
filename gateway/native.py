"""The gateway's hot path compiled by mypyc: one Python source, served compiled only when built from it.

The modules in :data:`MODULES` (the loop's cycle, its receive and send paths, the ECM emulator, the
lock-step engine and their helpers) are ordinary, type-annotated Python and stay the single source.
``make venv`` also compiles them with mypyc (:mod:`gateway.nativebuild`, ``python -m gateway.nativebuild``)
into one extension group under ``gateway/_native/``, next to a manifest holding the SHA-256 of the
sources it was compiled from.  ``import gateway`` (this module's :func:`install`) puts a finder first on
``sys.meta_path`` that serves those modules from the compiled group, and only when

* ``LOADERHIL_NATIVE`` is not ``0`` (``off``, ``false``, ``no``: the interpreted source, e.g. for a
  profiler that reads Python frames, or as the oracle the compiled build is tested against);
* the manifest's SHA-256 of every source equals the source's now (an edit after the build, a checkout of
  another revision: the whole group is left out, never half of it, since its modules call each other
  natively), and it was built for this interpreter (``sys.implementation.cache_tag`` and the extension
  suffix).

Otherwise every module is imported from its ``.py`` file as usual: the same behaviour, about half the
speed (docs/benchmarks.md, "The hot path compiled").  Nothing compiled sits next to the sources, so a
stale build can never shadow an edited file.  :func:`status` says which is in use and why; the
benchmarks report it.
"""
from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

#: the compiled modules, in build order (one mypyc group: they call each other natively)
MODULES: tuple[str, ...] = (
    "gateway.bus",
    "gateway.memo",
    "gateway.watchdog",
    "gateway.sequence",
    "gateway.telemetry",
    "gateway.rx",
    "gateway.tx",
    "gateway.loop",
    "gateway.ecm.shift_logic",
    "gateway.ecm.diagnostics",
    "gateway.ecm.emulator",
    "gateway.campaign.lockstep_bus",
    "gateway.campaign.capture",
    "gateway.campaign.simtime",
)
#: the group's name: its shared library is the top-level module ``<GROUP>__mypyc``
GROUP = "loaderhil_native"
ENV = "LOADERHIL_NATIVE"
_OFF = ("0", "off", "false", "no")

ROOT = Path(__file__).resolve().parent.parent           # the directory that holds the gateway package
BUILD_DIR = Path(__file__).resolve().with_name("_native")
MANIFEST = "manifest.json"


def module_path(name: str, root: Path = ROOT) -> Path:
    """The source file of module ``name`` under ``root``."""
    return root.joinpath(*name.split(".")).with_suffix(".py")


def source_digests(root: Path = ROOT, modules: tuple[str, ...] = MODULES) -> dict[str, str]:
    """SHA-256 of each module's source: the manifest keeps them, a build is current when all are equal."""
    return {name: hashlib.sha256(module_path(name, root).read_bytes()).hexdigest() for name in modules}


@dataclass(frozen=True)
class NativeStatus:
    """Whether the compiled group is used, and why (or why not)."""

    active: bool
    reason: str
    files: dict[str, str]               # module name -> compiled file (when active)

    def as_dict(self) -> dict:
        return {"active": self.active, "reason": self.reason, "modules": sum(n in self.files for n in MODULES)}


def probe(root: Path = ROOT, build_dir: Path = BUILD_DIR, env: str | None = None) -> NativeStatus:
    """Decide, without importing anything, whether the compiled group built in ``build_dir`` may serve
    the sources under ``root`` (the rules of the module docstring)."""
    env = os.environ.get(ENV) if env is None else env
    if env is not None and env.strip().lower() in _OFF:
        return NativeStatus(False, f"off ({ENV}={env})", {})
    man_path = build_dir / MANIFEST
    try:
        man = json.loads(man_path.read_text())
        modules = tuple(man["modules"])
        built_from = dict(man["sources"])
        files = {name: build_dir / rel for name, rel in man["files"].items()}
    except FileNotFoundError:
        return NativeStatus(False, "not built (make venv compiles it: python -m gateway.nativebuild)", {})
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return NativeStatus(False, f"unreadable manifest {man_path}: {exc}", {})
    if modules != MODULES:
        return NativeStatus(False, "built for another module list (rebuild: python -m gateway.nativebuild)", {})
    if man.get("cache_tag") != sys.implementation.cache_tag or \
            man.get("ext_suffix") != importlib.machinery.EXTENSION_SUFFIXES[0]:
        return NativeStatus(False, f"built for another Python ({man.get('cache_tag')}); rebuild", {})
    try:
        now = source_digests(root, modules)
    except OSError as exc:
        return NativeStatus(False, f"cannot read the sources: {exc}", {})
    changed = [n for n in modules if now[n] != built_from.get(n)]
    if changed:
        what = ", ".join(str(module_path(n, Path())) for n in changed[:3])
        return NativeStatus(False, f"stale: {what} changed since the build (rebuild: make venv)", {})
    missing = [str(p) for p in files.values() if not p.is_file()]
    if missing or set(files) != set(MODULES) | {f"{GROUP}__mypyc"}:
        return NativeStatus(False, f"incomplete build ({', '.join(missing[:2]) or 'module list'}); rebuild", {})
    return NativeStatus(True, "compiled (mypyc)", {n: str(p) for n, p in files.items()})


class _CompiledFinder(importlib.abc.MetaPathFinder):
    """Serves the compiled group's modules by name; every other name goes to the usual finders."""

    def __init__(self, files: dict[str, str]):
        self.files = files

    def find_spec(self, fullname, path=None, target=None):
        f = self.files.get(fullname)
        if f is None:
            return None
        return importlib.util.spec_from_file_location(fullname, f,
                                                      loader=importlib.machinery.ExtensionFileLoader(fullname, f))


_status: NativeStatus | None = None


def install() -> NativeStatus:
    """Put the finder in place when :func:`probe` allows it (once per process); the status."""
    global _status
    if _status is None:
        st = probe()
        if st.active and any(n in sys.modules for n in MODULES):
            # already imported from source (before gateway's __init__ ran): mixing would break the group
            st = NativeStatus(False, "some modules were already imported from source", {})
        if st.active:
            sys.meta_path.insert(0, _CompiledFinder(st.files))
        _status = st
    return _status


def status() -> NativeStatus:
    """Which build serves the modules: compiled, or the source (with the reason)."""
    return _status if _status is not None else install()


def loaded_compiled() -> list[str]:
    """The modules of :data:`MODULES` imported so far from a compiled file (a check for tests)."""
    return [n for n in MODULES if n in sys.modules
            and str(getattr(sys.modules[n], "__file__", "")).endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES))]
