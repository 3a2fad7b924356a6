import pytest

from twin import PRESETS, specimen_from_id


def test_presets_cover_paper_specimens():
    assert {"rib-01", "rib-02", "rib-03"} <= set(PRESETS)
    assert {f"skull-{c}" for c in "abcdef"} <= set(PRESETS)
    assert specimen_from_id("skull-e").porosity > specimen_from_id("skull-a").porosity


def test_hashed_ids_are_deterministic_and_distinct():
    a, b = specimen_from_id("rib-07"), specimen_from_id("rib-07")
    c = specimen_from_id("rib-08")
    assert a == b and a != c
    assert a.kind == "rib" and specimen_from_id("skull-x").kind == "skull"
    assert 0.9 <= a.hardness_cortical <= 1.12 and a.hardness_cancellous < a.hardness_cortical


@pytest.mark.parametrize("bad", ["femur-1", "rib-", "RIB-01", ""])
def test_unknown_id_names_id_and_prefixes(bad):
    with pytest.raises(ValueError) as err:
        specimen_from_id(bad)
    assert repr(bad) in str(err.value) and "rib-" in str(err.value) and "skull-" in str(err.value)
