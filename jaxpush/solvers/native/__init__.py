"""The block-tridiagonal solve as a native CPU kernel (XLA FFI), built on first use.

:func:`solve_with_last_covariance` computes what :func:`jaxpush.solvers.blocktri.solve_with_last_covariance`
computes (``x`` (..., N, 3) with ``H x = g`` and the last block of ``H⁻¹`` (..., 3, 3)), by the
sequential block Cholesky in ``blocktri_cpu.cc``, as one XLA custom call instead of the
~150 small kernels of the JAX cyclic reduction, whose cost in the window step is mostly
kernel launches (the README's results section and ``benchmarks/latency.py`` give the
figures).

The kernel is compiled with the system's C++ compiler (``$CXX``, else ``g++``, ``c++`` or
``clang++``) against the XLA FFI headers that ship with jaxlib, once per source and jaxlib
version, into ``$JAXPUSH_CACHE_DIR`` (default ``~/.cache/jaxpush``; see :func:`_cache_dir`).
Where that is not possible, or with ``JAXPUSH_NATIVE=0``, :func:`available` is False, :func:`reason` says
why, and the solvers use the JAX cyclic reduction (same results to ~1e-12; one warning).
CPU only: on other platforms the JAX path is lowered.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import jax
import jaxlib

TARGET = "jaxpush_blocktri_solve"
TARGET_MANY = "jaxpush_blocktri_solve_many"
SOURCE = Path(__file__).with_name("blocktri_cpu.cc")


def _cache_dir() -> Path:
    """``$JAXPUSH_CACHE_DIR``, else ``$XDG_CACHE_HOME/jaxpush`` (``~/.cache/jaxpush``); where
    that cannot be created, a per-user folder in the system's temporary directory."""
    if "JAXPUSH_CACHE_DIR" in os.environ:
        return Path(os.environ["JAXPUSH_CACHE_DIR"])
    folder = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "jaxpush"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return folder
    except OSError:
        return Path(tempfile.gettempdir()) / f"jaxpush-{os.getuid() if hasattr(os, 'getuid') else 'user'}"


def _compiler() -> str | None:
    return os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++") or shutil.which("clang++")


def build() -> Path:
    """Compile the kernel if its cached library is missing; returns the library's path.

    Raises ``RuntimeError`` (with the compiler's message) when it cannot be built."""
    key = hashlib.sha256(SOURCE.read_bytes() + f"{jaxlib.__version__} {sys.platform}".encode()).hexdigest()[:16]
    library = _cache_dir() / f"blocktri_cpu-{key}.so"
    if library.exists():
        return library
    compiler = _compiler()
    if compiler is None:
        raise RuntimeError("no C++ compiler ($CXX, g++, c++ or clang++) found")
    library.parent.mkdir(parents=True, exist_ok=True)
    partial = library.with_name(f"{library.name}.{os.getpid()}.tmp")
    command = [compiler, "-O2", "-std=c++17", "-shared", "-fPIC", "-I", jax.ffi.include_dir(), str(SOURCE),
               "-o", str(partial)]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    except (OSError, subprocess.TimeoutExpired) as error:
        raise RuntimeError(f"{' '.join(command)} failed: {error}") from error
    if done.returncode != 0:
        partial.unlink(missing_ok=True)
        raise RuntimeError(f"{' '.join(command)} failed:\n{done.stderr.strip()}")
    os.replace(partial, library)  # atomic: a concurrent process sees the old or the whole file
    return library


@functools.cache
def _load() -> str | None:
    """Build and register the kernel once; returns None on success, else the reason it is unavailable."""
    if os.environ.get("JAXPUSH_NATIVE", "1") == "0":
        return "disabled by JAXPUSH_NATIVE=0"
    try:
        library = ctypes.cdll.LoadLibrary(str(build()))
        jax.ffi.register_ffi_target(TARGET, jax.ffi.pycapsule(library.JaxpushBlocktriSolve), platform="cpu")
        jax.ffi.register_ffi_target(TARGET_MANY, jax.ffi.pycapsule(library.JaxpushBlocktriSolveMany), platform="cpu")
    except (RuntimeError, OSError, AttributeError) as error:
        return str(error)
    return None


def available() -> bool:
    """Whether the native kernel is built and registered (builds it on the first call)."""
    return _load() is None


def reason() -> str | None:
    """Why the native kernel is unavailable, or None when it is available."""
    return _load()


def solve_with_last_covariance(D, B, g):
    """``(x (..., N, 3), cov_last (..., 3, 3))`` for float64 ``D`` (..., N, 3, 3) (exactly
    symmetric), ``B`` (..., N−1, 3, 3), ``g`` (..., N, 3). CPU only; needs :func:`available`.
    Not differentiable by itself (:mod:`jaxpush.solvers.blocktri` supplies the derivatives)."""
    if not available():
        raise RuntimeError(f"the native block-tridiagonal solver is unavailable: {reason()}")
    out = (jax.ShapeDtypeStruct(g.shape, g.dtype), jax.ShapeDtypeStruct(D.shape[:-3] + (3, 3), D.dtype))
    return jax.ffi.ffi_call(TARGET, out, vmap_method="broadcast_all")(D, B, g)


def solve_many(D, B, G):
    """``X (..., m, N, 3)`` with ``H X[j] = G[j]`` for float64 ``D`` (..., N, 3, 3) (exactly
    symmetric), ``B`` (..., N−1, 3, 3) and m right-hand sides ``G`` (..., m, N, 3): one
    factorisation of H for all m. CPU only; needs :func:`available`; not differentiable by
    itself."""
    if not available():
        raise RuntimeError(f"the native block-tridiagonal solver is unavailable: {reason()}")
    return jax.ffi.ffi_call(TARGET_MANY, jax.ShapeDtypeStruct(G.shape, G.dtype), vmap_method="broadcast_all")(D, B, G)
