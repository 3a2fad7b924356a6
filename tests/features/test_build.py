import json
import shutil

import numpy as np
import polars as pl
import pytest
from click.testing import CliRunner

from features import FeatureSpec
from features.build import BuildConfig, build_dataset, load_dataset
from features.cli import main as features_cli

REQUIRED = ["session_id", "specimen", "episode", "t_ns", "v_f", "n", "a_p", "f_rms", "s_ent", "dT_label",
            "label_ok", "label_flag", "episode_start", "episode_end"]


@pytest.fixture(scope="module")
def dataset(rib_cuts, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "ribs"
    report = build_dataset(BuildConfig(sessions=rib_cuts, out=out))
    return out, report


def test_dataset_has_the_contract_columns_and_manifest(dataset, rib_cuts):
    out, report = dataset
    manifest, df = load_dataset(out)
    assert sorted(report.built) == ["cut-a", "cut-b"] and not report.skipped
    for c in REQUIRED + list(FeatureSpec().descriptor_names):
        assert c in df.columns, c
    assert manifest["feature_spec_hash"] == FeatureSpec().hash()
    assert manifest["observer_columns"] == list(FeatureSpec().feature_names)
    assert set(manifest["observer_modalities"]["force"]) >= {"f_rms", "fx_rms", "f_peak"}
    assert "s_ent" in manifest["observer_modalities"]["sound"]
    sha = json.loads((rib_cuts / "cut-a" / "session.json").read_text())["files"]["force.parquet"]["sha256"]
    assert manifest["inputs"]["cut-a"]["sha256"]["force.parquet"] == sha
    assert sorted(p.name for p in out.iterdir()) == ["dataset.json", "specimen=rib-01", "specimen=rib-02"]


def test_one_row_per_window_with_actions_in_force(dataset, rib_cuts):
    out, _ = dataset
    _, df = load_dataset(out)
    spec = FeatureSpec()
    from schemas import open_session

    b = open_session(rib_cuts / "cut-b")
    rows = df.filter(pl.col("session_id") == "cut-b").sort("t_ns")
    assert rows.height == spec.n_windows(len(b.force))
    t = (rows["t_ns"].to_numpy() - b.manifest.start_ns) / 1e9
    assert np.all(np.diff(t) == pytest.approx(spec.hop_s, abs=1e-6))
    before, after = rows.filter(pl.lit(t) < 6.9), rows.filter(pl.lit(t) >= 7.0)
    assert set(before["v_f"].to_list()) == {2.0} and set(after["v_f"].to_list()) == {4.0}
    assert rows["episode_start"].to_list()[0] and rows["episode_end"].to_list()[-1]
    assert rows["episode_start"].sum() == 1 and rows["episode_end"].sum() == 1
    ok = rows.filter(pl.col("label_ok"))
    assert ok.height > 0.3 * rows.height and ok["dT_label"].is_nan().sum() == 0
    assert rows.filter(~pl.col("label_ok"))["dT_label"].is_nan().all()


def test_rebuild_skips_unchanged_sessions(dataset, rib_cuts):
    out, _ = dataset
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*.parquet")}
    report = build_dataset(BuildConfig(sessions=rib_cuts, out=out))
    assert sorted(report.kept) == ["cut-a", "cut-b"] and not report.built
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.parquet")} == before


def test_a_broken_session_is_skipped_by_name_and_the_rest_built(rib_cuts, tmp_path):
    sessions = tmp_path / "sessions"
    shutil.copytree(rib_cuts / "cut-a", sessions / "cut-a")
    shutil.copytree(rib_cuts / "cut-b", sessions / "broken")
    (sessions / "broken" / "audio.parquet").write_bytes(b"not parquet")
    out = tmp_path / "ds"
    r = CliRunner().invoke(features_cli, ["build", str(sessions), "--out", str(out)])
    assert r.exit_code == 1
    assert "broken" in r.output and "audio.parquet" in r.output
    manifest, df = load_dataset(out)
    assert list(manifest["inputs"]) == ["cut-a"] and "broken" in manifest["skipped"]
    assert not list(out.rglob(".*tmp*"))  # nothing half-written
    r = CliRunner().invoke(features_cli, ["info", str(out)])
    assert r.exit_code == 0 and "rib-01" in r.output and "label coverage" in r.output


def test_two_folders_into_one_dataset_keep_both_and_a_name_clash_is_refused(rib_cuts, tmp_path):
    first, second, out = tmp_path / "grid", tmp_path / "random", tmp_path / "ds"
    shutil.copytree(rib_cuts / "cut-a", first / "cut-a")
    shutil.copytree(rib_cuts / "cut-b", second / "cut-b")
    shutil.copytree(rib_cuts / "cut-b", second / "cut-a")  # another recording under the same name
    build_dataset(BuildConfig(sessions=first, out=out))
    before = (out / json.loads((out / "dataset.json").read_text())["inputs"]["cut-a"]["file"]).read_bytes()
    report = build_dataset(BuildConfig(sessions=second, out=out))
    assert report.built == ["cut-b"] and "already in" in report.skipped["cut-a"]
    manifest, df = load_dataset(out)
    assert sorted(manifest["inputs"]) == ["cut-a", "cut-b"]  # the first folder's session is still listed
    assert manifest["inputs"]["cut-a"]["source"] == str((first / "cut-a").resolve())
    assert manifest["rows"] == df.height == sum(e["rows"] for e in manifest["inputs"].values())
    assert (out / manifest["inputs"]["cut-a"]["file"]).read_bytes() == before  # not overwritten


def test_other_spec_into_the_same_dataset_is_refused(dataset, rib_cuts):
    out, _ = dataset
    with pytest.raises(ValueError, match="FeatureSpec"):
        build_dataset(BuildConfig(sessions=rib_cuts, out=out, spec=FeatureSpec(hop_s=0.1)))


@pytest.mark.xdist_group("ray")
def test_a_build_on_ray_writes_the_rows_and_manifest_of_the_local_one(rib_cuts, tmp_path, ray_cluster):
    sessions = tmp_path / "sessions"
    for name in ("cut-a", "cut-b"):
        shutil.copytree(rib_cuts / name, sessions / name)
    shutil.copytree(rib_cuts / "cut-b", sessions / "broken")
    (sessions / "broken" / "audio.parquet").write_bytes(b"not parquet")  # a data fault: skipped, not retried
    for name, extra in (("local", []), ("ray", ["--executor", "ray", "--ray-address", ray_cluster, "--workers", "2"])):
        r = CliRunner().invoke(features_cli, ["build", str(sessions), "--out", str(tmp_path / name), *extra])
        assert r.exit_code == 1 and "skipped broken" in r.output.replace("[yellow]", ""), r.output
    (m_local, rows_local), (m_ray, rows_ray) = load_dataset(tmp_path / "local"), load_dataset(tmp_path / "ray")
    assert m_ray == m_local and list(m_ray["inputs"]) == ["cut-a", "cut-b"] and "broken" in m_ray["skipped"]
    assert rows_ray.height > 0 and rows_ray.equals(rows_local)
    assert not list((tmp_path / "ray").rglob(".*tmp*"))  # nothing half-written
