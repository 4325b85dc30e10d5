"""A past commit's ``jaxpush`` package, importable beside today's under another name.

Cross-process timing comparisons on a shared VM drift by tens of percent between processes
(CPU frequency, neighbours); two estimators timed tick by tick, alternately, in one process
see the same machine. :func:`import_past` extracts ``jaxpush/`` at a commit with
``git archive`` into a temporary folder, renames the package (``jaxpush`` → ``name`` in every
import, and the native kernel's XLA FFI target, which may be registered only once per
process) and imports it. Benchmarks only: it needs the repository's git history.
"""

from __future__ import annotations

import atexit
import importlib
import io
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_NATIVE_TARGET = '"jaxpush_blocktri_solve"'


def import_past(commit: str, name: str = "jaxpush_before"):
    """The ``jaxpush`` package as it was at ``commit``, imported as module ``name``.

    Raises ``RuntimeError`` when git cannot give the commit (no history in this checkout)."""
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
        source.write_text(text.replace(_NATIVE_TARGET, f'"{name}_blocktri_solve"'))
    sys.path.insert(0, str(folder))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(folder))
