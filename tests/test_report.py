"""benchmarks/report.py: docs/results.md and the README's headline table come from the JSON.

The script is imported from its path (it is not part of the package); nothing here runs an
estimator or compiles anything.
"""

import importlib.util
import json
import re
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load_report():
    spec = importlib.util.spec_from_file_location("benchmarks_report", ROOT / "benchmarks" / "report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


report = _load_report()
FILES = report.load(ROOT)
PAGE = report.generate_page(FILES)
NUMBER = re.compile(r"-?\d+(?:,\d{3})*(?:\.\d+)?(?:e[+-]\d+)?")


def test_generation_is_deterministic():
    again = _load_report()
    assert again.generate_page(again.load(ROOT)) == PAGE
    assert report.headline_table(report.load(ROOT)) == report.headline_table(FILES)


def test_quick_runs_are_left_out():
    assert FILES and not any(Path(name).stem.endswith("_quick") for name in FILES)


def test_known_values_appear_as_the_json_holds_them():
    fmt = report.fmt
    acc = FILES["benchmarks/results/accuracy.json"]["table2_rect1_plywood"]["window 200"]
    one = FILES["benchmarks/results/latency_one_thread.json"]
    w200 = next(w for w in one["window"] if w["size"] == 200)
    real = FILES["benchmarks/results/real.json"]["summary"]["hex"]
    live = FILES["benchmarks/results/live.json"]["idle"]
    gtsam = FILES["benchmarks/results/gtsam_peer.json"]["latency"][0]
    calibration = FILES["benchmarks/results/calibration.json"]["simulation"]["window200_held_out"]["e2e"]
    expected = [
        f"{fmt(acc['trans_mean_mm'])} ± {fmt(acc['trans_std_mm'])}",
        f"{fmt(acc['rot_mean_deg'])} ± {fmt(acc['rot_std_deg'])}",
        f"p50 {fmt(w200['p50_ms'])} ms, p99 {fmt(w200['p99_ms'])} ms",
        f"{fmt(real['window200']['trans_mm_mean'])} mm against {fmt(real['vision']['trans_mm_mean'])} mm",
        f"| {fmt(live['p50_ms'])} | {fmt(live['p99_ms'])} | {fmt(live['max_ms'])} |",
        f"| {gtsam['estimator']} | {fmt(gtsam['p50_ms'])} | {fmt(gtsam['p99_ms'])} |",
        f"{fmt(calibration['trans_mean_mm'])} ± {fmt(calibration['trans_std_mm'])}",
    ]
    for text in expected:
        assert text in PAGE, text


def _traceable(files: dict) -> set[str]:
    """Every number a table may show: each numeric value of ``files`` as :func:`fmt` writes it
    (and as a percentage, for fractions), and the numbers inside their keys and strings
    (labels such as "window 200")."""
    allowed = set()

    def walk(value):
        if isinstance(value, dict):
            for key, item in value.items():
                allowed.update(NUMBER.findall(str(key)))
                walk(item)
        elif isinstance(value, list):
            for item in value:
                walk(item)
        elif isinstance(value, bool):
            pass
        elif isinstance(value, (int, float)):
            allowed.add(report.fmt(value))
            allowed.add(report.fmt(100 * value))
        elif isinstance(value, str):
            allowed.update(NUMBER.findall(value))

    walk(files)
    return allowed


def _table_cells(text: str):
    """The cells of every markdown table in ``text``, header and rule rows left out."""
    rows = [line for line in text.splitlines() if line.startswith("|")]
    for i, line in enumerate(rows):
        if set(line) <= set("|-") or (i + 1 < len(rows) and set(rows[i + 1]) <= set("|-")):
            continue
        yield from (cell.strip() for cell in re.split(r"(?<!\\)\|", line)[1:-1])


def _sections() -> dict[str, list[str]]:
    """The JSON files each ``## `` section of the page reads."""
    bench = "benchmarks/results/{}.json".format
    reads = {title: [bench(stem) for stem in stems] for title, _, stems, _ in report.SECTIONS}
    reads["Headline"] = [bench(stem) for stem in ("accuracy", "latency", "latency_one_thread", "real")]
    reads["Experiments"] = [name for name in FILES if name.startswith("experiments/")]
    return reads


def test_every_number_in_a_table_comes_from_its_sections_json():
    reads = _sections()
    blocks = re.split(r"^## ", PAGE, flags=re.M)[1:]
    assert sorted(block.split("\n", 1)[0] for block in blocks) == sorted(reads)
    cells = 0
    for block in blocks:
        title, body = block.split("\n", 1)
        allowed = _traceable({name: FILES[name] for name in reads[title] if name in FILES})
        found = list(_table_cells(body))
        cells += len(found)
        strays = sorted({(number, cell) for cell in found for part in cell.split("–")
                         for number in NUMBER.findall(part) if number not in allowed})
        assert not strays, (title, strays[:10])
    assert cells > 500


def test_the_committed_page_is_the_generated_one():
    committed = (ROOT / report.PAGE).read_text()
    assert committed == PAGE, "docs/results.md is out of date: run `python benchmarks/report.py` and commit it"


def test_the_readme_headline_table_is_the_generated_one():
    table = report.readme_table((ROOT / report.README).read_text())
    assert table is not None, "README.md has no headline table between the markers"
    assert table == report.headline_table(FILES)


def _copy_tree(tmp_path: Path, readme: str) -> Path:
    for folder in report.FOLDERS:
        shutil.copytree(ROOT / folder, tmp_path / folder, ignore=shutil.ignore_patterns("*.png", "quick"))
    (tmp_path / "docs").mkdir()
    (tmp_path / report.PAGE).write_text(PAGE)
    (tmp_path / report.README).write_text(readme)
    return tmp_path


def test_check_passes_on_an_up_to_date_tree_and_names_what_differs(tmp_path):
    table = report.headline_table(FILES)
    root = _copy_tree(tmp_path, f"# x\n\n{report.START}\n{table}\n{report.END}\n\nmore\n")
    assert report.check(root) == []

    (root / report.PAGE).write_text(PAGE.replace("## Accuracy", "## Accuracy (edited)"))
    (problem,) = report.check(root)
    assert "docs/results.md" in problem

    (root / report.PAGE).write_text(PAGE)
    path = root / "benchmarks" / "results" / "accuracy.json"
    data = json.loads(path.read_text())
    data["table2_rect1_plywood"]["window 200"]["trans_mean_mm"] += 1.0
    path.write_text(json.dumps(data))
    problems = report.check(root)
    assert len(problems) == 2 and "README.md" in problems[1]


def test_check_fails_without_the_readme_markers(tmp_path):
    root = _copy_tree(tmp_path, "# x\n\nno table here\n")
    (problem,) = report.check(root)
    assert report.START in problem and "README.md" in problem


def test_write_readme_replaces_only_the_table():
    text = f"before\n{report.START}\n| old |\n|---|\n{report.END}\nafter\n"
    new = report.replace_readme_table(text, "| new |\n|---|")
    assert new == f"before\n{report.START}\n| new |\n|---|\n{report.END}\nafter\n"
    assert report.readme_table(new) == "| new |\n|---|"
    with pytest.raises(ValueError, match="markers"):
        report.replace_readme_table("no markers\n", "| new |")
