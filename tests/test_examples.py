"""The examples under examples/ run, at their smallest size, and do what they say."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

import jaxpush

optax = pytest.importorskip("optax")  # the learn extra

ROOT = Path(__file__).resolve().parents[1]


def load_example(name: str):
    """The module examples/<name>.py (examples/ is not a package)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow  # about a minute on two busy cores, most of it compiling the smoother's gradient
def test_learn_motion_model_trains_saves_and_runs_live(tmp_path, capsys):
    example = load_example("learn_motion_model")
    out = example.main(["--tiny", "--out", str(tmp_path)])
    history = out["history"]
    assert [h["step"] for h in history] == list(range(example.SIZES["tiny"]["steps"] + 1))
    # the gradient through the smoother reaches the MLP and is usable
    assert all(np.isfinite(h["grad_norm"]) and h["grad_norm"] > 0 for h in history)
    # Adam on the training logs lowers their loss (zero correction at the start: the default model)
    assert history[-1]["train"] < history[0]["train"]
    assert all(np.isfinite(h["held_out"]) for h in history)
    # early stopping: the best step has the lowest held-out loss of the steps where every smoother converged
    clean = [h["held_out"] for h in history if h["failed"] == 0]
    assert history[out["best_step"]]["failed"] == 0 and history[out["best_step"]]["held_out"] == min(clean)
    # the parameter file holds the learnt MLP and round-trips exactly
    assert out["same_weights"] and out["same_poses"]
    saved = json.loads(Path(out["params_path"]).read_text())
    assert "Residual" in json.dumps(saved)
    loaded = jaxpush.Params.load(out["params_path"])
    assert isinstance(loaded.motion_model, jaxpush.costs.motion_models.Residual)
    assert np.abs(np.asarray(loaded.motion_model.layers[-1][0])).max() > 0 or out["best_step"] == 0
    # the live smoother runs with it
    assert np.all(np.isfinite(out["window_before"])) and np.all(np.isfinite(out["window_after"]))
    curve = Path(out["curve"])
    assert curve.exists() and curve.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "held-out loss" in printed and "best" in printed
