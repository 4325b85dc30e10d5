"""A past commit's ``jaxpush`` package, importable beside today's under another name.

Cross-process timing comparisons on a shared VM drift by tens of percent between processes
(CPU frequency, neighbours); two estimators timed tick by tick, alternately, in one process
see the same machine. :func:`import_past` extracts ``jaxpush/`` at a commit with
``git archive`` into a temporary folder, renames the package (``jaxpush`` → ``name`` in every
import, and the native kernel's XLA FFI target, which may be registered only once per
process) and imports it from that folder by file location, so ``sys.path`` is never changed
and no other module can be picked up from the temporary folder. Benchmarks only: it needs the
repository's git history.
"""

from __future__ import annotations

import atexit
import importlib.util
import io
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_NATIVE_TARGETS = ("jaxpush_blocktri_solve", "jaxpush_blocktri_solve_many")  # its XLA FFI targets


def import_past(commit: str, name: str = "jaxpush_before"):
    """The ``jaxpush`` package as it was at ``commit``, imported as module ``name``.

    Raises ``RuntimeError`` when git cannot give the commit (no history in this checkout). As
    with ``import``, a module already imported under ``name`` is returned as it is."""
    if name in sys.modules:
        return sys.modules[name]
    try:
        archive = subprocess.run(["git", "-C", str(REPO), "archive", "--format=tar", commit, "jaxpush"],
                                 check=True, capture_output=True).stdout
    except (OSError, subprocess.CalledProcessError) as error:
        detail = getattr(error, "stderr", b"") or b""
        raise RuntimeError(f"cannot extract jaxpush at {commit!r} with git: "
                           f"{detail.decode(errors='replace').strip() or error}") from error
    folder = Path(tempfile.mkdtemp(prefix="jaxpush-past-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(folder, filter="data")
    package = folder / name
    (folder / "jaxpush").rename(package)
    pattern = re.compile(r"\bjaxpush\b")
    for source in package.rglob("*.py"):
        text = pattern.sub(name, source.read_text())
        for target in _NATIVE_TARGETS:
            text = text.replace(f'"{target}"', f'"{name}{target.removeprefix("jaxpush")}"')
        source.write_text(text)
    return _import_package(name, package)


def _import_package(name: str, package: Path):
    """Import the package folder ``package`` as top-level module ``name``.

    The module is registered in ``sys.modules`` before its ``__init__`` runs, so that the
    package's own ``import name.x`` and ``from name import y`` resolve to it; its submodules are
    found through ``submodule_search_locations`` (the package's ``__path__``). On failure the
    module and any submodules it imported are removed again, as a failed ``import`` does."""
    spec = importlib.util.spec_from_file_location(name, package / "__init__.py",
                                                  submodule_search_locations=[str(package)])
    if spec is None or spec.loader is None:
        raise RuntimeError(f"cannot import {package} as {name!r}: no package there")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        for key in [key for key in sys.modules if key == name or key.startswith(name + ".")]:
            del sys.modules[key]
        raise
    return module
