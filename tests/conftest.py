import os

# The suite's time is mostly XLA compiling small programs once each; LLVM's backend
# optimisations make that slower and the tests (correctness, not speed) gain nothing from
# them. Set before JAX starts its backend; a flag the caller sets wins. Benchmarks and the
# library itself run at XLA's default level.
if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

import jaxpush  # noqa: E402, F401  (enables float64 before any test builds arrays)

import jax  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs when a test module ends. An xdist worker runs many
    modules, and every compiled program keeps its machine code mapped in the worker; a
    worker late in a full run once aborted inside XLA's compiler (refine_adam's compile,
    on a 2-core VM whose vm.max_map_count is 65530). A module recompiles what it needs."""
    yield
    jax.clear_caches()
