"""The package as a user meets it: the public namespace, a light import, the optional extras
named when missing. (The layering rules are in test_layout.py.)"""

import ast
import subprocess
import sys
from pathlib import Path


SCRIPT = """
import sys
import jaxpush
# the subpackages work after a plain `import jaxpush`
assert callable(jaxpush.calibration.fit) and callable(jaxpush.calibration.residuals_at_truth)
assert callable(jaxpush.io.read_mitpush) and callable(jaxpush.sim.standard_procedure)
assert callable(jaxpush.evaluation.estimate) and len(jaxpush.costs.FACTORS) == 4
assert callable(jaxpush.io.mcap.read) and jaxpush.io.topics.FINGERS == "/fingers"
assert callable(jaxpush.realtime.use_one_cpu_thread) and jaxpush.CameraFrames is jaxpush.io.CameraFrames
# the optional extras are imported by name, not by `import jaxpush`
heavy = sorted(m for m in ("matplotlib", "h5py", "gtsam", "cv2", "foxglove", "zmq") if m in sys.modules)
print("heavy:", heavy)
"""


def test_public_namespace_and_light_import():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("heavy: []"), out.stdout


def _top_level_imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module.split(".")[0])
    return names


def test_tests_import_nothing_from_benchmarks_or_experiments():
    tests = sorted(Path(__file__).parent.glob("*.py"))
    bad = {f.name: sorted(_top_level_imports(f) & {"benchmarks", "experiments"}) for f in tests}
    assert not {k: v for k, v in bad.items() if v}


MISSING_EXTRA = """
import sys
sys.modules["zmq"] = None  # as if pyzmq were not installed
try:
    import jaxpush.live.server
except ImportError as error:
    print(error)
"""


def test_a_missing_extra_names_the_extra_to_install():
    out = subprocess.run([sys.executable, "-c", MISSING_EXTRA], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert 'jaxpush.live.server needs pyzmq: pip install "jaxpush[live]"' in out.stdout
