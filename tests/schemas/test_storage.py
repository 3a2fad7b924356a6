"""``schemas.storage`` against a real S3-compatible server on loopback (moto's server mode, no mocked
client): locations, staging an input through the cache, and an output's upload with its commit order."""

import hashlib
import json

import pytest

from schemas.errors import DataError, UsageError
from schemas.storage import (
    commit_order,
    display,
    is_remote,
    list_files,
    parse_location,
    remote_sha256,
    staged_input,
    staged_output,
    upload_file,
)

pytestmark = pytest.mark.xdist_group("s3")


def _tree(root, files: dict[str, bytes]):
    for rel, data in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(data)


def test_locations_local_file_urls_and_unknown_schemes(tmp_path):
    assert not is_remote(tmp_path) and not is_remote(f"file://{tmp_path}") and is_remote("s3://lab/x")
    assert parse_location(f"file://{tmp_path}").local() == tmp_path
    loc = parse_location("s3://k:s@lab/sessions/?endpoint_override=127.0.0.1:1&scheme=http")
    assert loc.remote and loc.path == "lab/sessions" and loc.display == "s3://lab/sessions/"
    assert loc.child("a/b.json").path == "lab/sessions/a/b.json"
    assert "endpoint_override" in loc.child("a").text and display(loc.child("a").text) == "s3://lab/sessions/a"
    with pytest.raises(UsageError, match="scheme 'nope'"):
        parse_location("nope://x/y")
    with pytest.raises(UsageError, match="bogus"):
        parse_location("s3://lab/x?bogus=1")


def test_a_scheme_pyarrow_does_not_know_goes_through_fsspec(tmp_path):
    with staged_output("memory://rlmacro-test/bundle", tmp_path / "cache") as out:
        _tree(out, {"config.json": b"{}", "model.bin": b"\x01" * 10})
    assert sorted(list_files(parse_location("memory://rlmacro-test/bundle"))) == ["config.json", "model.bin"]


def test_an_input_is_copied_once_and_verified_against_session_json(s3_server, tmp_path):
    loc = parse_location(s3_server("stage-in/sessions"))
    body = b"force table"
    manifest = {"files": {"force.parquet": {"sha256": hashlib.sha256(body).hexdigest()}}}
    for sid in ("s1", "s2"):
        _tree(tmp_path / "src" / sid, {"force.parquet": body, "raw.mcap": b"big", "session.json":
                                        json.dumps(manifest).encode()})
        for name in ("force.parquet", "raw.mcap", "session.json"):
            upload_file(tmp_path / "src" / sid / name, loc, f"{sid}/{name}")
    upload_file(tmp_path / "src" / "s1" / "force.parquet", loc, "half-pushed/force.parquet")  # no session.json
    lines = []
    with staged_input(loc.text, tmp_path / "cache", include=("session.json", "*.parquet"), sessions=True,
                      log=lines.append) as local:
        got = sorted(p.relative_to(local).as_posix() for p in local.rglob("*") if p.is_file())
    assert got == ["s1/force.parquet", "s1/session.json", "s2/force.parquet", "s2/session.json"]
    assert "4 files down" in lines[0]
    with staged_input(loc.text, tmp_path / "cache", include=("session.json", "*.parquet"), sessions=True,
                      log=lines.append):
        pass
    assert "down" not in lines[1] and "4 reused" in lines[1]
    upload_file(tmp_path / "src" / "s1" / "raw.mcap", loc, "s2/force.parquet")  # damaged at the location
    with pytest.raises(DataError, match="s2/force.parquet: SHA-256 differs from its session.json"):
        with staged_input(loc.text, tmp_path / "cache", sessions=True):
            pass


def test_an_output_is_committed_last_and_an_interrupted_upload_resumes(s3_server, tmp_path, monkeypatch):
    """An evaluation-like tree: each trial's session.json / summary.json after its files, eval.json last;
    after an interruption nothing marks the output whole, and the next run sends only what is missing."""
    url = s3_server("stage-out/eval")
    files = {"eval.json": b"{}", "eval.md": b"# eval", "figures/a.png": b"png",
             "learned/t0/force.parquet": b"f" * 100, "learned/t0/session.json": b"{}",
             "learned/t0/summary.json": b"{}"}
    sent = []

    def interrupted(src, loc, rel, on_bytes=None):  # Ctrl-C (or a dropped connection) after three files
        if len(sent) == 3:
            raise KeyboardInterrupt
        sent.append(rel)
        return upload_file(src, loc, rel, on_bytes)

    with monkeypatch.context() as m:
        m.setattr("schemas.storage.upload_file", interrupted)
        with pytest.raises(KeyboardInterrupt):
            with staged_output(url, tmp_path / "cache") as out:
                _tree(out, files)
    assert sent == ["eval.md", "figures/a.png", "learned/t0/force.parquet"]
    assert set(list_files(parse_location(url))) == set(sent)  # no commit file: not an evaluation yet
    lines = []
    with staged_output(url, tmp_path / "cache", log=lines.append) as out:
        assert sorted(p.name for p in out.rglob("*.json")) == ["eval.json", "session.json", "summary.json"]
    assert "3 files up" in lines[0]
    assert commit_order(files)[-3:] == ["learned/t0/session.json", "learned/t0/summary.json", "eval.json"]
    loc = parse_location(url)
    assert set(list_files(loc)) == set(files)
    assert remote_sha256(loc, "figures/a.png") == hashlib.sha256(b"png").hexdigest()


def test_an_output_run_again_sends_only_its_changes_and_deletes_nothing_there(s3_server, tmp_path):
    url = s3_server("stage-out/dataset")
    with staged_output(url, tmp_path / "c1") as out:
        _tree(out, {"dataset.json": b"{}", "specimen=a/s1.parquet": b"1", "specimen=a/s2.parquet": b"2"})
    lines = []
    with staged_output(url, tmp_path / "c2", log=lines.append) as out:  # another machine: a cold cache
        assert (out / "specimen=a/s1.parquet").read_bytes() == b"1"
        (out / "specimen=a/s2.parquet").unlink()
        (out / "dataset.json").write_bytes(b"{}")  # rewritten, the same content: not sent again
        (out / "specimen=a/s1.parquet").write_bytes(b"one")
    assert "3 files down" in lines[0] and "1 file up" in lines[0] and "1 file the run removed kept there" in lines[0]
    loc = parse_location(url)
    assert sorted(list_files(loc)) == ["dataset.json", "specimen=a/s1.parquet", "specimen=a/s2.parquet"]
    assert remote_sha256(loc, "specimen=a/s1.parquet") == hashlib.sha256(b"one").hexdigest()
    with staged_output(url, tmp_path / "c1", log=lines.append) as out:  # the first cache catches up
        assert (out / "specimen=a/s1.parquet").read_bytes() == b"one"
    assert "1 file down" in lines[1] and "2 reused" in lines[1]


def test_a_failed_block_sends_nothing_and_keeps_its_work_for_the_next_run(s3_server, tmp_path):
    url = s3_server("stage-out/failed")
    with pytest.raises(RuntimeError):
        with staged_output(url, tmp_path / "cache") as out:
            _tree(out, {"config.json": b"{}"})
            raise RuntimeError("training failed")
    assert list_files(parse_location(url)) == {}
    with staged_output(url, tmp_path / "cache") as out:  # the next run finds the work kept in the cache
        assert (out / "config.json").read_bytes() == b"{}"
    assert list(list_files(parse_location(url))) == ["config.json"]


def test_runtime_eval_names_a_bundle_url_that_holds_no_bundle(s3_server, tmp_path):
    from click.testing import CliRunner

    from runtime.cli import main

    r = CliRunner().invoke(main, ["eval", "--specimens", "rib-a", "--policy", s3_server("none/policy"),
                                  "--observer", s3_server("none/observer"), "--out", s3_server("none/eval"),
                                  "--cache", str(tmp_path)])
    assert r.exit_code == 2
    assert r.output.strip().splitlines()[-1] == "error: --policy s3://lab/none/policy is not a bundle folder"
    assert list_files(parse_location(s3_server("none"))) == {}
