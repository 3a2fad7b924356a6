"""``acq push`` to a real S3-compatible server on loopback (moto's server mode), and ``features build``
from the pushed sessions into a dataset at a URL."""

import json
import shutil

import pytest
from click.testing import CliRunner

from acq.cli import main as acq_main
from acq.push import PushConfig, push
from schemas import sha256_file
from schemas.storage import list_files, parse_location, remote_sha256, staged_input

pytestmark = pytest.mark.xdist_group("s3")


@pytest.fixture(scope="module")
def sessions(twin_session, tmp_path_factory):
    """A folder of two finished 3 s twin sessions (rib-01, rib-02)."""
    from acq.recorder import RecordConfig, record

    root = tmp_path_factory.mktemp("push_sessions")
    shutil.copytree(twin_session, root / twin_session.name)
    record(RecordConfig(out=root, specimen="rib-02", v_f=2.0, n=25000, a_p=1.5, duration_s=3.0, seed=2,
                        session_id="second"))
    return root


def _local_files(folder):
    return {p.relative_to(folder).as_posix(): p for p in folder.rglob("*") if p.is_file()}


def test_push_uploads_every_file_verified_with_session_json_last(sessions, s3_server, tmp_path):
    folder = sessions / "shared"
    seen = []
    report = push(PushConfig(source=folder, dest=s3_server("push/one")), on_file=lambda name, what: seen.append(name))
    files = _local_files(folder)
    assert seen[-1] == "shared/session.json" and len(seen) == len(files) and report.verified == []
    dest = parse_location(s3_server("push/one/shared"))
    assert set(list_files(dest)) == set(files)
    assert all(remote_sha256(dest, rel) == sha256_file(path) for rel, path in files.items())
    r = CliRunner().invoke(acq_main, ["push", str(folder), s3_server("push/one")])  # again: all there already
    assert r.exit_code == 0, r.output
    assert f"0 files uploaded (0.0 MB), {len(files)} already there" in r.output and "MB/s" in r.output
    push(PushConfig(source=folder, dest=str(tmp_path / "mirror")))  # a local folder is a destination too
    assert {rel: sha256_file(p) for rel, p in _local_files(tmp_path / "mirror" / "shared").items()} == {
        rel: sha256_file(p) for rel, p in files.items()}


def test_an_interrupted_push_run_again_sends_only_what_is_missing_or_wrong(sessions, s3_server):
    import boto3

    folder, done = sessions / "second", []

    def stop_after_four(name, what):
        done.append(name)
        if len(done) == 4:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        push(PushConfig(source=folder, dest=s3_server("push/resume")), on_file=stop_after_four)
    dest = parse_location(s3_server("push/resume/second"))
    assert len(list_files(dest)) == 4 and "session.json" not in list_files(dest)  # not a session yet
    with staged_input(s3_server("push/resume"), sessions=True) as local:
        assert not local.exists()
    damaged = done[1].split("/", 1)[1]  # same size, other bytes
    size = (folder / damaged).stat().st_size
    boto3.client("s3", endpoint_url=s3_server.endpoint, aws_access_key_id="test", aws_secret_access_key="test",
                 region_name="us-east-1").put_object(Bucket="lab", Key=f"push/resume/second/{damaged}",
                                                     Body=b"x" * size)
    report = push(PushConfig(source=folder, dest=s3_server("push/resume")))
    n = len(_local_files(folder))
    assert len(report.uploaded) == n - 4 + 1 and f"second/{damaged}" in report.uploaded
    assert sorted(report.verified) == sorted(done[:1] + done[2:4])
    assert remote_sha256(dest, damaged) == sha256_file(folder / damaged) and "session.json" in list_files(dest)


def test_a_session_not_finished_or_changed_is_refused(sessions, s3_server, tmp_path):
    changed = tmp_path / "bad" / "changed"
    shutil.copytree(sessions / "shared", changed)
    with open(changed / "force.parquet", "r+b") as fh:
        fh.seek(100)
        fh.write(b"\x00\x01\x02")
    unfinished = tmp_path / "bad" / "unfinished"
    shutil.copytree(sessions / "shared", unfinished)
    m = json.loads((unfinished / "session.json").read_text())
    (unfinished / "session.json").write_text(json.dumps({**m, "status": "incomplete"}))
    for folder, message in ((changed, "force.parquet: SHA-256 differs from the manifest"),
                            (unfinished, "session status is 'incomplete', not complete")):
        r = CliRunner().invoke(acq_main, ["push", str(folder), s3_server("push/refused")])
        assert r.exit_code == 2 and message in r.output
        assert [line for line in r.output.splitlines() if line.startswith("error:")] == r.output.splitlines()[-1:]
    assert list_files(parse_location(s3_server("push/refused"))) == {}
    shutil.copytree(sessions / "second", tmp_path / "bad" / "good")
    r = CliRunner().invoke(acq_main, ["push", str(tmp_path / "bad"), s3_server("push/refused")])
    assert r.exit_code == 1 and "skipped changed:" in r.output and "skipped unfinished:" in r.output
    assert {rel.split("/")[0] for rel in list_files(parse_location(s3_server("push/refused")))} == {"good"}


def test_features_build_from_s3_sessions_to_an_s3_dataset_equals_the_local_build(sessions, s3_server, tmp_path):
    from features.build import BuildConfig, build_dataset, load_dataset
    from features.cli import main as features_main

    build_dataset(BuildConfig(sessions=sessions, out=tmp_path / "local"))
    push(PushConfig(source=sessions, dest=s3_server("build/sessions")))
    args = ["build", s3_server("build/sessions"), "--out", s3_server("build/ds"), "--cache", str(tmp_path / "c1")]
    r = CliRunner().invoke(features_main, args)
    assert r.exit_code == 0, r.output
    assert "2 built, 0 unchanged" in r.output and "s3://lab/build/ds" in r.output
    with staged_input(s3_server("build/ds"), tmp_path / "check") as ds:
        assert load_dataset(ds)[1].equals(load_dataset(tmp_path / "local")[1])
    r = CliRunner().invoke(features_main, args)  # again: nothing downloaded, nothing built
    assert "0 built, 2 unchanged" in r.output and " down " not in r.output and " up " not in r.output
    r = CliRunner().invoke(features_main, args[:-1] + [str(tmp_path / "c2")])  # a cold cache: still incremental
    assert r.exit_code == 0 and "0 built, 2 unchanged" in r.output
    r = CliRunner().invoke(features_main, ["info", s3_server("build/ds"), "--cache", str(tmp_path / "c2")])
    assert r.exit_code == 0 and "s3://lab/build/ds  118 rows, 2 sessions" in r.output
