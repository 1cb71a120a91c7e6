"""The agent-query probe (audit/agent_probe.py): targets, decoded features and R^2 by hand, the
ridge probe on data with a known answer, and `causalvad agent-use --probe-frames` on a smoke run."""

import json

import numpy as np
import pytest
from audit_pairs import smoke_world_and_run

from causalvad.audit.agent_probe import PROBE_TARGETS, Probe, agent_targets, decoded_features, r2, r2_interval


def test_targets_by_hand():
    boxes = np.zeros((2, 7))
    boxes[0, :2] = [1.0, 2.0]
    boxes[1, :2] = [-3.0, 5.0]
    velocities = np.array([[0.0, 4.0], [3.0, 4.0]])
    future = np.zeros((2, 6, 2))
    future[0, :, 0] = 1.0
    future[0, :, 1] = 2.0 + np.array([2.0, 4.0, 6.0, 8.0, 9.0, 10.0])  # 1 m in the last 0.5 s: 2 m/s at the end
    mask = np.ones((2, 6), bool)
    mask[1, 5] = False  # no 3 s position: speed change and travel unknown
    t = agent_targets(boxes, velocities, future, mask)
    assert t.shape == (2, len(PROBE_TARGETS))
    assert np.allclose(t[0], [1.0, 2.0, 4.0, 2.0 - 4.0, 10.0])
    assert np.allclose(t[1, :3], [-3.0, 5.0, 5.0]) and np.isnan(t[1, 3:]).all()


def test_decoded_features_are_the_targets_from_the_most_likely_mode():
    boxes = np.zeros((2, 7))
    boxes[0, :2] = [1.0, 2.0]
    boxes[1, :2] = [0.0, 0.0]
    velocities = np.array([[3.0, 4.0], [0.0, 1.0]])
    trajs = np.zeros((2, 3, 6, 2))
    trajs[0, 2, -2:] = [[1.0, 6.0], [1.0, 8.0]]  # mode 2: 2 m in the last 0.5 s, ends 6 m from the centre
    trajs[0, 0, -2:] = [[9.0, 9.0], [0.0, 0.0]]  # a less likely mode, ignored
    trajs[1, 0, -1] = [3.0, 4.0]  # mode 0: from (0, 0) in its fifth step to (3, 4)
    scores = np.array([[0.1, 0.2, 0.7], [0.5, 0.3, 0.2]])
    f = decoded_features(boxes, velocities, trajs, scores)
    assert f.shape == (2, len(PROBE_TARGETS))
    assert np.allclose(f, [[1.0, 2.0, 5.0, 4.0 - 5.0, 6.0], [0.0, 0.0, 1.0, 10.0 - 1.0, 5.0]])


def test_r2_by_hand():
    assert r2(np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0, 4.0]), 2.0) == pytest.approx(0.5)
    assert r2(np.array([1.0, 2.0, 3.0]), np.array([2.0, 2.0, 2.0]), 2.0) == 0.0
    assert np.isnan(r2(np.array([2.0, 2.0]), np.array([1.0, 3.0]), 2.0))


def test_r2_interval_resamples_scenes_as_a_ratio_of_sums():
    # scene a: SSE 0.5 of SST 2; scene b: SSE 2 of SST 8; every draw of scenes gives R^2 = 0.75
    y, fitted = np.array([0.0, 2.0, -1.0, 3.0]), np.array([0.5, 1.5, 0.0, 2.0])
    scenes = np.array(["a", "a", "b", "b"])
    assert r2(y, fitted, 1.0) == pytest.approx(0.75)
    lo, hi = r2_interval(y, fitted, 1.0, scenes, replicates=200)
    assert lo == pytest.approx(0.75) and hi == pytest.approx(0.75)
    # scene b alone fits worse (SSE 4 of SST 8): the interval then spans the two scenes' values
    lo, hi = r2_interval(y, np.array([0.5, 1.5, 1.0, 3.0]), 1.0, scenes, replicates=200)
    assert lo == pytest.approx(0.5) and hi == pytest.approx(0.75)
    assert np.isnan(r2_interval(y, fitted, 1.0, np.array(["a"] * 4))).all()


def _data(rng, n):
    x = rng.normal(size=(n, 8)) * np.arange(1, 9)  # unequal scales: the probe standardises
    y = np.stack([x[:, 0] - 2 * x[:, 3], 3 * x[:, 7] + 1.0, rng.normal(size=n),  # the third is unrelated to x
                  x[:, 1], x[:, 2] + x[:, 5]], axis=1)
    return x, y + 0.01 * rng.normal(size=y.shape), np.arange(n) // 10


def test_the_probe_reads_what_is_linear_in_the_features_and_not_what_is_not():
    rng = np.random.default_rng(0)
    x, y, groups = _data(rng, 2000)
    y[::7, 4] = np.nan  # missing targets are left out of that target only
    probe = Probe().fit(x, y, groups)
    xs, ys, scenes = _data(rng, 500)
    s = probe.score(xs, ys, scenes, replicates=200)
    for name in ("x", "y", "speed_change", "travel_3s"):
        assert s[name]["r2"] > 0.99, name
    for name in PROBE_TARGETS:
        lo, hi = s[name]["ci"]
        assert lo <= s[name]["r2"] <= hi, name
    assert s["speed"]["r2"] < 0.02 and s["speed"]["rows"] == 500
    assert probe.fit_rows["travel_3s"] == 2000 - len(range(0, 2000, 7)) and probe.fit_rows["x"] == 2000
    assert set(probe.alpha) == set(PROBE_TARGETS) and all(a in probe.alphas for a in probe.alpha.values())
    with pytest.raises(ValueError, match=r"expected \(n, d\)"):
        Probe().fit(x, y[:, :3], groups)


def test_agent_use_with_a_probe_on_a_smoke_run(tmp_path_factory, capsys):
    from causalvad.cli import main

    world, run = smoke_world_and_run(tmp_path_factory.mktemp("probe"))
    out = tmp_path_factory.mktemp("probe_out") / "use.json"
    assert main(["agent-use", "--checkpoint", str(run), "--data", str(world), "--splits", "val", "--probe-frames", "16",
                 "--out", str(out), "--quiet"]) == 0
    probe = json.loads(out.read_text())["probe"]
    assert probe["fit"]["split"] == "train" and probe["fit"]["frames"] == 16 and probe["fit"]["rows"] >= 2
    val = probe["splits"]["val"]
    assert val["frames"] == 12 and set(val) == {"frames", "objects", "agents", "decoded"}
    assert val["agents"]["x"]["rows"] == val["objects"]["x"]["rows"] == val["decoded"]["x"]["rows"]
    assert len(val["agents"]["speed"]["ci"]) == 2
    assert "what the agent path holds" in capsys.readouterr().out
    with pytest.raises(SystemExit) as done:  # a usage error, before anything loads
        main(["agent-use", "--checkpoint", str(run), "--data", str(world), "--probe-frames", "-1"])
    assert done.value.code == 2 and "argument --probe-frames: -1 is below 0" in capsys.readouterr().err
