"""``train observer`` / ``train policy`` with a dataset URL and bundles at URLs, against a real
S3-compatible server on loopback (moto's server mode): the bundle loads and predicts as a local one."""

import numpy as np
import pytest
from click.testing import CliRunner

from schemas.storage import list_files, parse_location, staged_input
from training.cli import main

pytestmark = pytest.mark.xdist_group("s3")


def _upload(folder, s3_server, prefix):
    import boto3

    s3 = boto3.client("s3", endpoint_url=s3_server.endpoint, aws_access_key_id="test",
                      aws_secret_access_key="test", region_name="us-east-1")
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            s3.upload_file(str(p), "lab", f"{prefix}/{p.relative_to(folder).as_posix()}")


def test_observer_and_policy_from_a_dataset_url_to_bundle_urls(synth_dataset, s3_server, tmp_path):
    from features.build import load_dataset
    from training import load_observer, load_policy
    from training.policy.infer import N_OBS

    _upload(synth_dataset, s3_server, "train/ds")
    opts = ["--epochs", "1", "--history", "8", "--modality", "force", "--seed", "1"]
    cache = ["--cache", str(tmp_path / "cache")]
    r = CliRunner().invoke(main, ["observer", str(synth_dataset), "--out", str(tmp_path / "local"), *opts])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["observer", s3_server("train/ds"), "--out", s3_server("train/obs"), *opts, *cache])
    assert r.exit_code == 0, r.output
    assert "force: wrote s3://lab/train/obs (test R^2" in r.output
    assert {"config.json", "model.safetensors", "normalisation.json"} <= set(list_files(parse_location(
        s3_server("train/obs"))))
    df = load_dataset(synth_dataset)[1]
    with staged_input(s3_server("train/obs"), tmp_path / "elsewhere") as bundle:  # a cache of its own
        assert np.array_equal(load_observer(bundle).predict(df), load_observer(tmp_path / "local").predict(df))
    r = CliRunner().invoke(main, ["observer", s3_server("train/ds"), "--out", s3_server("train/obs"), *opts, *cache])
    assert r.exit_code == 2 and "--overwrite" in r.output  # an existing bundle at a URL is kept, as a local one
    r = CliRunner().invoke(main, ["policy", s3_server("train/ds"), "--observer", s3_server("train/obs"),
                                  "--out", s3_server("train/pol"), "--steps", "20", *cache])
    assert r.exit_code == 0, r.output
    with staged_input(s3_server("train/pol"), tmp_path / "elsewhere") as bundle:
        policy = load_policy(bundle)
        assert policy.act(np.zeros((1, N_OBS + policy.n_clusters), np.float32)).shape == (1, 3)
