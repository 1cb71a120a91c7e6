import pytest

from causalvad.config import ConfigError, apply_overrides, from_dict, to_dict
from causalvad.scis.config import SCISConfig


def test_defaults_are_the_papers():
    cfg = SCISConfig()
    assert cfg.k == (10, 3, 6) and cfg.algorithm == "kmeans++" and cfg.mode == "none"
    assert not cfg.uses_pdm and not cfg.uses_idm
    assert SCISConfig(mode="both").uses_pdm and SCISConfig(mode="both").uses_idm


def test_overrides_and_round_trip_through_a_dict():
    cfg = apply_overrides(SCISConfig(), ["mode=both", "k=[5, 2, 3]", "algorithm=kmedoids", "idm_hidden=512"])
    assert cfg.k == (5, 2, 3) and cfg.mode == "both" and cfg.algorithm == "kmedoids" and cfg.idm_hidden == 512
    assert apply_overrides(SCISConfig(), ["k=20,5,10"]).k == (20, 5, 10)
    assert from_dict(SCISConfig, to_dict(cfg)) == cfg


@pytest.mark.parametrize("override,needle", [
    ("mode=half", "scis.mode"), ("k=[5, 2]", "scis.k"), ("algorithm=dbscan", "scis.algorithm"),
    ("collect=everything", "scis.collect"), ("object_threshold=1.5", "scis.object_threshold"),
    ("num_heads=0", "scis.num_heads"),
])
def test_bad_values_name_the_field(override, needle):
    with pytest.raises(ConfigError, match=needle):
        apply_overrides(SCISConfig(), [override])


def test_faiss_has_no_kmedoids():
    with pytest.raises(ConfigError, match="faiss"):
        SCISConfig(backend="faiss", algorithm="kmedoids")
