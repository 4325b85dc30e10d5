"""The package as a user meets it: the public namespace, a light import, and the layering rule."""

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "jaxpush"

SCRIPT = """
import sys
import jaxpush
# the subpackages work after a plain `import jaxpush`
assert callable(jaxpush.calibration.fit) and callable(jaxpush.calibration.residuals_at_truth)
assert callable(jaxpush.io.read_mitpush) and callable(jaxpush.sim.standard_procedure)
assert callable(jaxpush.evaluation.estimate) and len(jaxpush.costs.FACTORS) == 4
heavy = sorted(m for m in ("matplotlib", "h5py", "gtsam", "cv2", "mcap", "foxglove") if m in sys.modules)
print("heavy:", heavy)
"""


def test_public_namespace_and_light_import():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("heavy: []"), out.stdout


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_costs_and_solvers_import_nothing_from_sim_io_or_calibration():
    forbidden = ("jaxpush.sim", "jaxpush.io", "jaxpush.calibration", "jaxpush.evaluation", "jaxpush.peers")
    files = sorted((PACKAGE / "costs").rglob("*.py")) + sorted((PACKAGE / "solvers").rglob("*.py"))
    assert len(files) >= 10
    bad = {str(f.relative_to(PACKAGE)): sorted(m for m in _imports(f) if m.startswith(forbidden)) for f in files}
    assert not {k: v for k, v in bad.items() if v}


def test_tests_import_nothing_from_benchmarks_or_experiments():
    tests = sorted(Path(__file__).parent.glob("*.py"))
    bad = {f.name: sorted(m for m in _imports(f) if m.split(".")[0] in ("benchmarks", "experiments")) for f in tests}
    assert not {k: v for k, v in bad.items() if v}
