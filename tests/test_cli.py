"""The command line: one-line errors and non-zero exits on bad input (formats.md §5)."""

from __future__ import annotations

from app.cli import main


def test_train_include_filters_sequences(workcell_small, tmp_path, capsys):
    data, _ = workcell_small
    rc = main(["train", "workcell", "--data", str(data), "--annotations", str(data / "annotations"), "--include", "no-such-*", "--out", str(tmp_path / "m.json")])
    assert rc == 2
    assert "no workcell package under" in capsys.readouterr().err and not (tmp_path / "m.json").exists()


def test_recognize_missing_model_is_one_line_error(tabletop_small, tmp_path, capsys):
    data, pkgs = tabletop_small
    rc = main(["recognize", str(pkgs[0]), "--model", str(tmp_path / "missing.json"), "--out", str(tmp_path / "r.json")])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("actrec recognize: error:") and "model file not found" in err and "\n" not in err


def test_bad_package_path(tmp_path, capsys):
    rc = main(["evaluate", "--results", str(tmp_path / "none"), "--annotations", str(tmp_path)])
    assert rc == 2 and "no such result file or directory" in capsys.readouterr().err


def test_train_and_recognize_leave_no_temporary_files(workcell_small, tmp_path, monkeypatch):
    """The work folders for extracted packages are removed, also when the command fails."""
    import tempfile

    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    data, pkgs = workcell_small
    model = tmp_path / "m.json"
    assert main(["train", "workcell", "--data", str(data), "--annotations", str(data / "annotations"), "--out", str(model)]) == 0
    assert main(["recognize", str(pkgs[-1]), "--model", str(model), "--out", str(tmp_path / "r.json")]) == 0
    assert main(["train", "workcell", "--data", str(data), "--annotations", str(data / "annotations"), "--include", "none-*", "--out", str(model)]) == 2
    assert list(scratch.iterdir()) == []
