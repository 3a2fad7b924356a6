"""The live view of a closed-loop trial: belief, actions, events and the path reach a client on loopback,
with the values the session file holds for the same times."""

import json
import time

import polars as pl
import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from acq.live import LiveAddress, open_live
from acq.live_probe import Probe
from runtime.config import TrialConfig
from runtime.trial import run_trial

pytest.importorskip("websockets")


def test_a_client_sees_the_belief_and_the_actions_of_a_trial(bundles_dir, bundles, tmp_path, live_port):
    obs, pol = bundles_dir
    cfg = TrialConfig(policy=pol, observer=obs, out=tmp_path, specimen="rib-02", max_duration_s=4.0)
    view = open_live(LiveAddress("127.0.0.1", live_port))
    with view:
        probe = Probe(view.port).start()
        assert probe.connected()
        time.sleep(0.3)
        summary = run_trial(cfg, bundles, 0, constant=False, live=view)
        assert view.wait_published()
        time.sleep(0.5)
    got = probe.stop()
    assert summary["live_drops"] == 0
    assert set(got.messages) == set(got.channels)  # every advertised channel, belief included
    events = pl.read_parquet(tmp_path / summary["session"] / "events.parquet")
    beliefs = {t: json.loads(d) for t, d in events.filter(pl.col("kind") == "belief").select("t_ns", "detail").rows()}
    live = got.messages["/runtime/belief"]
    assert len(live) == len(beliefs)
    for t, payload in live:
        b = json.loads(payload)
        assert b["dT_hat"] == pytest.approx(beliefs[t]["dT_hat"]) and b["p"] == pytest.approx(beliefs[t]["p"])
        assert b["dT_max"] == 30.0
    actions = [json.loads(p) for _, p in got.messages["/runtime/action"]]
    assert {"policy", "sent", "source"} <= set(actions[-1]) and actions[-1]["source"] == "learned"
    names = {Log.FromString(p).name for _, p in got.messages["/events"]}
    assert {"start", "phase", "belief", "action"} <= names
    scene = SceneUpdate.FromString(got.messages["/live/path"][-1][1])
    assert scene.entities[0].lines and got.messages["/tf"]
