"""Shared fixtures: whole twin line cuts, recorded once per test process."""

import pytest


@pytest.fixture(scope="session")
def rib_cuts(tmp_path_factory):
    """Two complete line cuts (rib-01 at 3 mm/s, rib-02 at 2 mm/s with a depth step) -> folder of sessions."""
    from acq.recorder import RecordConfig, ScheduleStep, record

    out = tmp_path_factory.mktemp("rib_cuts")
    record(RecordConfig(out=out, specimen="rib-01", v_f=3.0, n=20000, a_p=1.0, seed=11, session_id="cut-a"))
    record(RecordConfig(out=out, specimen="rib-02", v_f=2.0, n=25000, a_p=1.5, seed=12, session_id="cut-b",
                        schedule=(ScheduleStep(7.0, 4.0, 15000, 1.5),)))
    return out
