"""Issue 15's p target per world: the card's mean predicted p against the observed outlier
fraction, world by world (urban-1 and urban-2 are one world)."""

import numpy as np

from scancov_train import card


def test_world_of_strips_the_seed_only():
    assert card.world_of("urban-2") == "urban"
    assert card.world_of("mixed-12") == "mixed"
    assert card.world_of("riverside02") == "riverside02"
    assert card.world_of("highway-3-rough0.02") == "highway-3-rough0.02"
    assert card.world_of("nuscenes_keyframes") == "nuscenes_keyframes"


def test_world_rates_pool_seeds_and_skip_frames_without_samples():
    seqs = ["urban-1", "urban-1", "urban-2", "tunnel-1", "tunnel-1"]
    has = np.array([True, True, True, True, False])
    observed = np.array([0.0, 0.1, 0.2, 0.5, 0.9])
    p = np.array([0.05, 0.05, 0.2, 0.1, 0.99])
    got = card.world_outlier_rates(seqs, has, observed, {"PointNet": p})
    assert list(got) == ["urban", "tunnel"]
    assert got["urban"]["frames"] == 3
    assert np.isclose(got["urban"]["observed"], 0.1)
    assert np.isclose(got["urban"]["mean_p"]["PointNet"], 0.1)
    # the tunnel's frame without samples is left out of both means
    assert got["tunnel"]["frames"] == 1
    assert np.isclose(got["tunnel"]["observed"], 0.5)
    assert np.isclose(got["tunnel"]["mean_p"]["PointNet"], 0.1)

    lines = card.world_p_lines({"by_world": got})
    urban = next(l for l in lines if l.startswith("| urban |"))
    tunnel = next(l for l in lines if l.startswith("| tunnel |"))
    assert "0.100 ✓" in urban
    assert "0.100 ✗" in tunnel  # 0.4 off the observed 0.5


def test_no_two_part_method_no_world_table():
    got = card.world_outlier_rates(["urban-1"], np.array([True]), np.array([0.1]), {})
    assert card.world_p_lines({"by_world": got}) == []
    assert card.world_p_lines({}) == []
