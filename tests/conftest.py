import os

# The suite's time is mostly XLA compiling small programs once each; LLVM's backend
# optimisations make that slower and the tests (correctness, not speed) gain nothing from
# them. Set before JAX starts its backend; a flag the caller sets wins. Benchmarks and the
# library itself run at XLA's default level.
if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

import jaxpush  # noqa: E402, F401  (enables float64 before any test builds arrays)
