"""Process set-up for a hardware loop that calls the window smoother once per tick.

XLA's CPU backend runs a computation on a pool of worker threads, one per CPU the
process may use, and hands kernels over ~1000 elements (and independent kernels) to
them. A window step is a few hundred tiny kernels, so the hand-overs dominate, and waking
a thread on another (idle, virtual) CPU costs far more than one on the same CPU. Hence
:func:`use_one_cpu_thread`: one worker thread, and the calling thread on that worker's
CPU. ``benchmarks/latency.py --one-thread`` measures it against the default pool (the
README's results section quotes the figures). Batch work (``smooth`` on long logs,
``vmap`` over many logs) can gain from the pool, so this is opt-in.
"""

from __future__ import annotations

import os

import jax


def _backend_started() -> bool:
    """Whether XLA's backends have been started in this process.

    JAX has no public query for this: ``jax.extend.backend.backends()`` and ``get_backend()``
    *start* the backends, which is what the caller must avoid. So this asks JAX's private
    ``xla_bridge.backends_are_initialized`` (present in jax 0.4 to 0.10); should a later jax
    move it, the check is skipped (returns False) rather than breaking the call.
    """
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # pragma: no cover - depends on the jax version
        return False


def use_one_cpu_thread(pin_caller: bool = True) -> int:
    """Give XLA's CPU backend a single worker thread; returns the CPU that thread runs on.

    The pool is sized from the CPUs the process may run on when the backend starts, so this
    restricts the calling thread to one CPU, starts the backend (its threads inherit that
    CPU), and then, with ``pin_caller=True`` (the default), leaves the calling thread on the
    same CPU, so that handing work to the worker never wakes another CPU; with
    ``pin_caller=False`` the calling thread gets its CPU set back. Threads the caller starts
    later inherit its CPU set. Call it before the first JAX computation (``import jaxpush`` is
    fine); afterwards it raises ``RuntimeError``. Linux only (``os.sched_setaffinity``).
    """
    if _backend_started():
        raise RuntimeError("use_one_cpu_thread() must run before the first JAX computation "
                           "(the CPU backend's thread pool is already started)")
    if not hasattr(os, "sched_setaffinity"):
        raise RuntimeError("use_one_cpu_thread() needs os.sched_setaffinity (Linux)")
    cpus = os.sched_getaffinity(0)
    worker = min(cpus)
    os.sched_setaffinity(0, {worker})
    try:
        jax.devices("cpu")
    finally:
        if not pin_caller:
            os.sched_setaffinity(0, cpus)
    return worker


_compiles = [0]


def _on_event(event: str, duration: float, **kwargs) -> None:
    if event == "/jax/core/compile/backend_compile_duration":
        _compiles[0] += 1


def compile_count() -> int:
    """XLA compilations in this process since the first call (a hardware loop should see none
    after its first tick). Counts ``jax.monitoring``'s backend-compile events; the listener
    is registered on the first call."""
    if not getattr(compile_count, "_listening", False):
        jax.monitoring.register_event_duration_secs_listener(_on_event)
        compile_count._listening = True
    return _compiles[0]


def resident_mb() -> float:
    """This process's resident memory (MiB; Linux's ``/proc/self/statm``, NaN elsewhere)."""
    try:
        with open("/proc/self/statm") as stream:
            return int(stream.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return float("nan")
