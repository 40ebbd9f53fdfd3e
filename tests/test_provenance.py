"""The commit a record names: ``+dirty`` for edited source, not for the run's own records."""

import os
import subprocess

from mboil_jax.util.provenance import git_commit


def _repo(tmp_path):
    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True,
                       env={**os.environ, "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t",
                            "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@t"})
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "code.py").write_text("x = 1\n")
    (tmp_path / "experiments" / "results").mkdir(parents=True)
    (tmp_path / "experiments" / "results" / "cell.json").write_text("{}\n")
    git("init", "-q")
    git("add", ".")
    git("commit", "-q", "-m", "init")


def test_result_edits_keep_the_commit_clean_and_source_edits_mark_it_dirty(tmp_path, monkeypatch):
    monkeypatch.delenv("MBOIL_COMMIT", raising=False)
    _repo(tmp_path)
    head = subprocess.check_output(["git", "rev-parse", "HEAD"], cwd=tmp_path, text=True).strip()
    sub = str(tmp_path / "pkg")
    assert git_commit(sub) == head
    (tmp_path / "experiments" / "results" / "cell.json").write_text('{"score": 1}\n')  # a record rewritten
    (tmp_path / "experiments" / "results" / "new.json").write_text("{}\n")  # and one added
    assert git_commit(sub) == head
    (tmp_path / "experiments" / "results" / "cell.json").unlink()  # a stale record set aside
    assert git_commit(sub) == head
    (tmp_path / "pkg" / "code.py").write_text("x = 2\n")
    assert git_commit(sub) == head + "+dirty"


def test_the_override_wins_and_no_repository_reads_unknown(tmp_path, monkeypatch):
    monkeypatch.setenv("MBOIL_COMMIT", "abc123")
    assert git_commit(str(tmp_path)) == "abc123"
    monkeypatch.delenv("MBOIL_COMMIT")
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path.parent))
    assert git_commit(str(tmp_path)) == "unknown"
