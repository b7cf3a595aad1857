"""--out's write probe (experiments.cli.out_dir_arg) when two runs probe one new folder at
once: the other run's folder is used and left to it, a folder removed underneath is probed
again, and only what this probe made is removed."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest

from experiments import cli


def test_a_new_nested_folder_is_probed_and_nothing_is_left(tmp_path):
    out = tmp_path / "a" / "b" / "c"
    assert cli.out_dir_arg(str(out)) == str(out)
    assert list(tmp_path.iterdir()) == []  # a, b and c made and removed again


def test_a_folder_another_run_makes_meanwhile_is_used_and_left_to_it(tmp_path, monkeypatch):
    out = tmp_path / "shared" / "run"
    real_mkdir = Path.mkdir
    raced = []

    def mkdir(self, *args, **kwargs):  # the other run makes "shared" first
        if self == out.parent and not raced:
            raced.append(self)
            real_mkdir(self)
            raise FileExistsError(17, "File exists", str(self))
        return real_mkdir(self, *args, **kwargs)

    monkeypatch.setattr(Path, "mkdir", mkdir)
    assert cli.out_dir_arg(str(out)) == str(out)
    assert raced == [out.parent]
    # "shared" is the other run's: kept; "run" was this probe's: removed; no probe file left
    assert out.parent.is_dir() and list(out.parent.iterdir()) == []


def test_a_folder_removed_underneath_is_probed_again(tmp_path, monkeypatch):
    out = tmp_path / "new"
    real_mkstemp = tempfile.mkstemp
    calls = []

    def mkstemp(*args, **kwargs):  # the other run's cleanup removes "new" once
        calls.append(kwargs.get("dir"))
        if len(calls) == 1:
            Path(kwargs["dir"]).rmdir()
        return real_mkstemp(*args, **kwargs)

    monkeypatch.setattr(cli.tempfile, "mkstemp", mkstemp)
    assert cli.out_dir_arg(str(out)) == str(out)
    assert len(calls) == 2 and not out.exists()


def test_a_folder_that_keeps_vanishing_is_refused_naming_it(tmp_path, monkeypatch):
    def mkstemp(*args, **kwargs):
        raise FileNotFoundError(2, "No such file or directory", str(kwargs.get("dir")))

    monkeypatch.setattr(cli.tempfile, "mkstemp", mkstemp)
    import argparse

    with pytest.raises(argparse.ArgumentTypeError, match="cannot write a folder at .*gone"):
        cli.out_dir_arg(str(tmp_path / "gone"))


def test_a_file_in_the_way_of_a_parent_is_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    import argparse

    with pytest.raises(argparse.ArgumentTypeError, match="cannot write a folder"):
        cli.out_dir_arg(str(tmp_path / "f" / "sub"))
