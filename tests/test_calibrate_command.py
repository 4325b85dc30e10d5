"""``jaxpush calibrate``: its split and usage errors (the run itself, with the end-to-end
method, is in test_calibration_e2e.py, which shares its compiles)."""

import pytest

from jaxpush import cli
from jaxpush.cli import calibrate as calibrate_command


def test_split_holds_out_every_kth_file():
    assert calibrate_command.split(list("abcdefg"), 3) == (list("abdeg"), list("cf"))
    assert calibrate_command.split(list("abc"), 0) == (list("abc"), [])


@pytest.mark.parametrize("argv, message", [
    (["calibrate", "missing.h5", "--out", "p.json"], "missing.h5: no such file"),
    (["calibrate", "log.txt", "--out", "p.json"], "log.txt: not a log jaxpush reads"),
    (["calibrate", "log.mcap", "--hold-out", "1", "--out", "p.json"], "--hold-out 1 would hold out every file"),
    (["calibrate", "log.mcap", "--out", "p.json"], "--hold-out 2: needs at least 2 files"),
    (["calibrate", "log.mcap", "--hold-out", "0", "--out", "no/where/p.json"], "not a file in an existing folder"),
])
def test_usage_errors(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "log.txt").write_text("")
    (tmp_path / "log.mcap").write_bytes(b"")
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def _score(worse):
    return {"fitted": {"window": {"translation_mm": 1.5, "rotation_deg": 2.78}},
            "base": {"window": {"translation_mm": 1.25, "rotation_deg": 1.68}}, "worse": worse, "logs": 3}


def test_held_out_comparison_prints_a_worse_line_naming_the_axes(capsys):
    calibrate_command._print_held_out(_score(["translation", "rotation"]), "mle", 200)
    printed = capsys.readouterr().out
    assert "held out (3 log(s)), window 200" in printed
    assert "mle      translation 1.50 mm, rotation 2.78°" in printed
    assert "default  translation 1.25 mm, rotation 1.68°" in printed
    assert ("WORSE than the base in translation and rotation on the held-out logs (translation 1.50 mm against "
            "1.25 mm; rotation 2.78 deg against 1.68 deg)") in printed


def test_held_out_comparison_without_worse_axes_or_held_out_files(capsys):
    calibrate_command._print_held_out(_score([]), "e2e", 20)
    calibrate_command._print_held_out(None, "mle", 20)
    printed = capsys.readouterr().out
    assert "WORSE" not in printed and "the e2e fit is no worse than the base" in printed
    assert "no held-out files" in printed
