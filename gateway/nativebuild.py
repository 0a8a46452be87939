"""Compile the gateway's hot path (:data:`gateway.native.MODULES`) with mypyc into ``gateway/_native/``.

    python -m gateway.nativebuild [--force] [--quiet]

``make venv`` runs it after the editable install; it does nothing when the build in place was made from
the sources as they are now (the manifest's SHA-256 per source, :func:`gateway.native.probe`).  mypyc type-checks the
modules (mypy), generates C and builds one extension group with setuptools' ``build_ext`` in a
temporary directory (nothing is written next to the sources: pyproject.toml is not read, so the venv's
setuptools need not understand its metadata); the group is then moved into place in one rename, with a
manifest of what it was built from.  Exit 0 built or already current, 2 the build failed (the
interpreted sources keep working; the compile error is on stderr).
"""
from __future__ import annotations

import argparse
import importlib.machinery
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from gateway.native import BUILD_DIR, GROUP, MANIFEST, MODULES, ROOT, module_path, probe, source_digests


class NativeBuildError(Exception):
    """mypyc or the C compiler refused the modules."""


def build(root: Path = ROOT, build_dir: Path = BUILD_DIR, *, verbose: bool = False) -> dict:
    """Compile :data:`MODULES` under ``root`` into ``build_dir``; the manifest written."""
    try:
        from mypyc.build import mypycify  # noqa: PLC0415 - only the build needs mypyc and setuptools
        from setuptools import Distribution  # noqa: PLC0415
    except ImportError as exc:
        raise NativeBuildError(f"mypyc or setuptools is not installed ({exc}); pip install mypy setuptools") from exc
    t0 = time.perf_counter()
    sources = source_digests(root)
    rel = [str(module_path(m, Path())) for m in MODULES]
    build_dir.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="loaderhil-native-") as tmp:
        t = Path(tmp)
        cwd = os.getcwd()
        os.chdir(root)              # mypyc names the modules by their paths from here
        try:
            exts = mypycify(rel, opt_level="3", debug_level="1", target_dir=str(t / "c"), group_name=GROUP,
                            verbose=verbose)
            dist = Distribution({"name": "loaderhil-native", "ext_modules": exts})
            cmd = dist.get_command_obj("build_ext")
            cmd.build_lib = str(t / "lib")
            cmd.build_temp = str(t / "obj")
            dist.run_command("build_ext")
        except SystemExit as exc:                    # mypyc reports type errors by exiting
            raise NativeBuildError(f"mypyc refused the modules (exit {exc.code}); see the errors above") from exc
        except Exception as exc:                     # setuptools' CompileError, LinkError, ...
            raise NativeBuildError(f"{type(exc).__name__}: {exc}") from exc
        finally:
            os.chdir(cwd)
        suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
        stage = t / "stage"
        files: dict[str, str] = {}
        for name in (*MODULES, f"{GROUP}__mypyc"):
            src = t / "lib" / Path(*name.split(".")).with_suffix(suffix)
            if not src.is_file():
                raise NativeBuildError(f"the build made no {src.name} for {name}")
            dst = stage / src.relative_to(t / "lib")
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
            files[name] = str(dst.relative_to(stage))
        import mypy.version  # noqa: PLC0415
        man = {"modules": list(MODULES), "sources": sources, "files": files,
               "cache_tag": sys.implementation.cache_tag, "ext_suffix": suffix,
               "mypy": mypy.version.__version__, "built_s": round(time.perf_counter() - t0, 1)}
        (stage / MANIFEST).write_text(json.dumps(man, indent=1) + "\n")
        # into place in one rename (a process importing meanwhile sees the old build or the new one)
        old = build_dir.with_name(build_dir.name + ".old")
        shutil.rmtree(old, ignore_errors=True)
        if build_dir.exists():
            build_dir.rename(old)
        shutil.move(str(stage), str(build_dir))
        shutil.rmtree(old, ignore_errors=True)
    return man


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gateway.nativebuild", description=__doc__.split("\n\n")[0])
    ap.add_argument("--force", action="store_true", help="rebuild even when the build in place is current")
    ap.add_argument("--quiet", action="store_true", help="say nothing when the build is current")
    ap.add_argument("--verbose", action="store_true", help="show mypyc's and the compiler's commands")
    args = ap.parse_args(argv)
    st = probe(env="1")
    if st.active and not args.force:
        if not args.quiet:
            print(f"loaderhil: the compiled hot path is current ({len(MODULES)} modules)")
        return 0
    print(f"loaderhil: compiling the gateway's hot path with mypyc ({len(MODULES)} modules, about a minute; "
          f"was: {st.reason})", flush=True)
    try:
        man = build(verbose=args.verbose)
    except NativeBuildError as exc:
        print(f"loaderhil: native build failed: {exc}", file=sys.stderr)
        return 2
    print(f"loaderhil: compiled {len(man['modules'])} modules in {man['built_s']} s into {BUILD_DIR}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
