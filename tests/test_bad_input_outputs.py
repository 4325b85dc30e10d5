"""The command line's rule for every file it writes: an output that is one of the inputs (by
identity: a hard or symbolic link too) is refused before any work, and an existing output is
replaced only by a complete new one (a temporary file renamed over it), so a failed run
leaves it whole."""

import os
import stat

import pytest

from jaxpush import cli
from jaxpush.cli._common import replacing, same_file


def _refused(argv, capsys, *words):
    with pytest.raises(SystemExit) as info:
        cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1 and err.startswith("jaxpush: error: "), err
    for word in words:
        assert word in err, (word, err)


@pytest.fixture
def folder(tmp_path):
    (tmp_path / "in.mcap").write_bytes(b"\x89MCAP0\r\n not a whole log, but an input all the same")
    for name in ("a.mcap", "b.mcap", "cam.json", "t.json", "img1.png", "img2.png", "tag.png", "frame.png"):
        (tmp_path / name).write_bytes(name.encode())
    return tmp_path


def test_same_file_sees_paths_and_links(folder):
    os.link(folder / "in.mcap", folder / "hard.mcap")
    os.symlink(folder / "in.mcap", folder / "soft.mcap")
    assert same_file(folder / "in.mcap", folder / "hard.mcap") and same_file(folder / "soft.mcap", folder / "in.mcap")
    assert same_file(folder / "in.mcap", folder / "sub" / ".." / "in.mcap")
    assert not same_file(folder / "in.mcap", folder / "a.mcap") and not same_file(folder / "in.mcap", folder / "new")


@pytest.mark.parametrize("argv, words", [
    (["estimate", "{d}/in.mcap", "-o", "{d}/in.mcap"], ["-o", "overwrite the input"]),
    (["estimate", "{d}/in.mcap", "-o", "{d}/hard.mcap"], ["-o", "hard.mcap", "overwrite the input"]),
    (["estimate", "{d}/in.mcap", "-o", "{d}/out.mcap", "--figure", "{d}/hard.png"], ["--figure", "overwrite the input"]),
    (["estimate", "{d}/in.mcap", "-o", "{d}/out.mcap", "--figure", "{d}/errors.mcap"], ["--figure", "image file"]),
    (["estimate", "{d}/in.mcap", "-o", "{d}/out.png", "--figure", "{d}/out.png"], ["the same file as -o"]),
    (["estimate", "{d}/in.mcap", "-o", "{d}/cam.png", "--params", "{d}/cam.png"], ["overwrite the input"]),
    (["convert", "{d}/in.mcap", "-o", "{d}/soft.mcap"], ["-o", "overwrite the input"]),
    (["calibrate", "{d}/a.mcap", "{d}/b.mcap", "--out", "{d}/a.mcap"], ["--out", "overwrite the input (log 1"]),
    (["calibrate", "{d}/a.mcap", "{d}/a.mcap", "--out", "{d}/p.json"], ["given twice"]),
    (["detect", "{d}/frame.png", "--camera", "{d}/cam.json", "--tag-size", "0.04", "--tag-height", "0.02", "-o",
      "{d}/cam.json"], ["overwrite the input (--camera"]),
    (["detect", "{d}/frame.png", "--camera", "{d}/cam.json", "--tag-size", "0.04", "--tag-height", "0.02", "--into",
      "{d}/a.mcap", "-o", "{d}/hard-a.mcap"], ["overwrite the input (--into"]),
    (["calibrate-camera", "{d}/img1.png", "{d}/img2.png", "--table-tag", "{d}/tag.png", "--tag-size", "0.08",
      "--out", "{d}/img2.png"], ["--out", "overwrite the input (image 2"]),
    (["serve", "--shape", "rect1", "--params", "{d}/t.json", "--stats", "{d}/t.json"], ["--stats", "--params"]),
    (["serve", "--shape", "rect1", "--params", "{d}/t.json", "--record", "{d}/t.json"], ["--record", "--params"]),
    (["serve", "--shape", "rect1", "--record", "{d}/s.mcap", "--stats", "{d}/s.mcap"], ["the same file as --record"]),
])
def test_an_output_that_is_an_input_is_refused_before_any_work(folder, capsys, argv, words, monkeypatch):
    os.link(folder / "in.mcap", folder / "hard.mcap")
    os.link(folder / "in.mcap", folder / "hard.png")
    os.symlink(folder / "in.mcap", folder / "soft.mcap")
    os.link(folder / "a.mcap", folder / "hard-a.mcap")
    (folder / "t.json").write_text('{"format": "jaxpush.params"}')  # a --params file (refused before it is read)
    before = {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}
    if "--params" in argv and argv[0] == "serve":  # a parameter file that could be read
        from jaxpush import Params
        Params.default().save(folder / "t.json")
        before["t.json"] = (folder / "t.json").read_bytes()
    _refused([a.replace("{d}", str(folder)) for a in argv], capsys, *words)
    after = {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}
    assert after == before  # nothing written, nothing removed


def test_a_failed_run_leaves_the_old_output_whole_and_a_good_one_replaces_it(folder, capsys):
    old = b"the results of an earlier run"
    (folder / "out.mcap").write_bytes(old)
    assert cli.main(["estimate", str(folder / "in.mcap"), "-o", str(folder / "out.mcap")]) == 2  # a corrupt input
    assert "not a readable MCAP file" in capsys.readouterr().err
    assert (folder / "out.mcap").read_bytes() == old
    assert cli.main(["simulate", "--pushes", "1", "--seed", "3", "-o", str(folder / "out.mcap")]) == 0
    new = (folder / "out.mcap").read_bytes()
    assert new != old and new.startswith(b"\x89MCAP")
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(os.stat(folder / "out.mcap").st_mode) == 0o666 & ~mask  # as a new file's
    assert not [p.name for p in folder.iterdir() if p.name.startswith(".out.mcap.")]  # no temporary left


def test_replacing_keeps_the_old_file_on_an_error_and_cleans_up(tmp_path):
    target = tmp_path / "figure.png"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with replacing(target) as written:
            assert written.parent == tmp_path and written.suffix == ".png" and written != target
            written.write_bytes(b"half")
            raise RuntimeError("the writer failed")
    assert target.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["figure.png"]
    with replacing(target) as written:
        written.write_bytes(b"new")
    assert target.read_bytes() == b"new" and sorted(p.name for p in tmp_path.iterdir()) == ["figure.png"]
