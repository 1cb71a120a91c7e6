"""The agent-use diagnosis: matching, attention statistics, the matched-agent removal; and the
planner's / motion's key selection (VAD's select_and_pad_query / select_and_pad_pred_map)."""

import math

import numpy as np
import pytest
import torch
from audit_pairs import smoke_world_and_run

from causalvad.audit.agent_use import (
    agent_use,
    attention_stats,
    lead_index,
    match_indices,
    summarize_agent_use,
)
from causalvad.data.store import open_store
from causalvad.engine.inference import load_trained
from causalvad.model.config import model_preset, with_changes
from causalvad.model.toy_samples import toy_batch
from causalvad.model.vad import VAD


def test_matching_is_greedy_by_score_one_to_one_within_the_distance():
    pred = np.array([[0.0, 0.0], [0.5, 0.0], [10.0, 0.0], [20.0, 0.0]])
    scores = np.array([0.2, 0.9, 0.5, 0.8])
    gt = np.array([[0.4, 0.0], [10.0, 2.5], [21.0, 0.0]])
    # query 1 (score 0.9) takes GT 0; query 0 (0.2) finds it taken; query 2 is 2.5 m from GT 1: too far
    assert match_indices(pred, scores, gt).tolist() == [-1, 0, -1, 2]
    assert match_indices(pred, scores, gt, max_dist_m=3.0).tolist() == [-1, 0, 1, 2]
    assert match_indices(pred, scores, np.zeros((0, 2))).tolist() == [-1] * 4


def test_the_lead_is_the_nearest_agent_ahead_in_the_lane():
    gt = np.array([[0.0, -5.0], [3.0, 4.0], [1.0, 12.0], [-0.5, 8.0], [0.0, 40.0]])
    assert lead_index(gt) == 3  # behind, next lane, farther, nearest ahead in the lane, out of range
    assert lead_index(gt[[0, 1, 4]]) == -1 and lead_index(np.zeros((0, 2))) == -1


def test_attention_stats_by_hand():
    a = np.array([[0.5, 0.25, 0.25, 0.0], [0.25, 0.25, 0.25, 0.25]])
    m = np.array([[True, False, False, False], [False, False, True, True]])
    s = attention_stats(a, m)
    assert np.allclose(s["share_matched"], [0.5, 0.5])
    assert np.allclose(s["uniform_share"], [0.25, 0.5])
    assert np.allclose(s["entropy"], [1.5 * math.log(2), math.log(4)])
    assert np.allclose(s["max_weight"], [0.5, 0.25])
    with pytest.raises(ValueError, match="expected two"):
        attention_stats(a, m[:, :3])


def test_summary_means_skip_nan_and_count_frames():
    arrays = {"scene": np.array(["a", "a", "b", "c"]), "matched": np.array([1, 0, 2, 1]),
              "share_matched": np.array([0.1, 0.0, 0.3, 0.2]), "uniform_share": np.array([0.1, 0.0, 0.2, 0.1]),
              "entropy": np.ones(4), "max_weight": np.ones(4), "removed_m": np.array([1.0, np.nan, 2.0, 3.0]),
              "lead_weight": np.array([np.nan, np.nan, 4.0, np.nan])}
    s = summarize_agent_use(arrays, replicates=200)
    assert s["frames"] == 4 and s["frames_with_agent"] == 3 and s["mean_matched"] == 1.0
    assert s["removed_m"]["value"] == 2.0 and s["removed_m"]["frames"] == 3
    assert s["lead_weight"]["value"] == 4.0 and s["lead_weight"]["frames"] == 1
    lo, hi = s["removed_m"]["ci"]
    assert 1.0 <= lo <= 2.0 <= hi <= 3.0


def test_agent_use_on_a_smoke_run(tmp_path_factory):
    world, run = smoke_world_and_run(tmp_path_factory.mktemp("agent_use"))
    model, _, _ = load_trained(run / "last.pt")
    val = open_store(world, "val")
    out = agent_use(model, val)
    n = len(val)
    assert out["share_matched"].shape == (n,) and np.all((out["share_matched"] >= 0) & (out["share_matched"] <= 1 + 1e-6))
    none = out["matched"] == 0
    assert np.all(np.isnan(out["removed_m"][none])) and np.all(out["removed_m"][~none] >= 0)
    assert np.allclose(out["share_matched"][none], 0.0)
    lead = out["lead_weight"][np.isfinite(out["lead_weight"])]
    assert np.all(lead >= 0) and np.all(np.isnan(out["lead_weight"][none]))


def _model(**changes):
    torch.manual_seed(0)
    return VAD(with_changes(model_preset("smoke"), **changes)).eval()


def test_masked_agents_do_not_reach_the_plan_and_the_null_token_keeps_a_key():
    model = _model(planning_query_threshold=0.5, planning_null_token=True)
    batch = toy_batch(2)
    agents = torch.randn(2, 16, 32)
    xy = torch.rand(2, 16, 2)
    scores = torch.zeros(2, 16)
    scores[:, :3] = 0.9  # three confident agents
    args = (torch.randn(2, 8, 32), torch.rand(2, 8, 20, 2), batch.inputs.command, batch.inputs.ego_status.float())
    with torch.no_grad():
        base = model.planning(agents, xy, args[0], args[1], args[2], args[3], scores, torch.ones(2, 8))
        changed = agents.clone()
        changed[:, 3:] = torch.randn(2, 13, 32)  # only the masked ones
        same = model.planning(changed, xy, args[0], args[1], args[2], args[3], scores, torch.ones(2, 8))
        moved = agents.clone()
        moved[:, 0] += 5.0  # a confident one
        other = model.planning(moved, xy, args[0], args[1], args[2], args[3], scores, torch.ones(2, 8))
        nothing = model.planning(agents, xy, args[0], args[1], args[2], args[3], torch.zeros(2, 16), torch.ones(2, 8))
    assert torch.allclose(base.plan, same.plan, atol=1e-6)
    assert not torch.allclose(base.plan, other.plan, atol=1e-4)
    assert torch.all(base.agent_attention[:, 3:] == 0) and torch.all(base.agent_attention.sum(-1) < 1)
    assert torch.isfinite(nothing.plan).all() and torch.all(nothing.agent_attention == 0)  # only the null key left


def test_vad_tiny_reads_every_agent_and_a_threshold_needs_the_null_token():
    cfg = model_preset("tiny")
    assert cfg.planning_query_threshold == 0.0 and not cfg.planning_null_token and cfg.motion_map_keys == "near_confident"
    with pytest.raises(ValueError, match="planning_null_token"):
        with_changes(model_preset("smoke"), planning_query_threshold=0.5)


def test_motion_reads_only_confident_map_elements_near_each_agent():
    model = _model()
    motion = model.motion
    b, q, m = 1, 16, 8
    objects, elements = torch.randn(b, q, 32), torch.randn(b, m, 32)
    agent_xy = torch.full((b, q, 2), 0.5)
    points = torch.full((b, m, 20, 2), 0.5)
    points[:, 4:] = 0.95  # elements 4.. lie far from every agent (0.45 * sqrt 2 > 0.2)
    scores = torch.ones(b, m)
    scores[:, 2:4] = 0.1  # elements 2, 3 are near but not confident
    with torch.no_grad():
        base = motion(objects, elements, agent_xy, points, scores)
        changed = elements.clone()
        changed[:, 2:] = torch.randn(b, 6, 32)
        same = motion(objects, changed, agent_xy, points, scores)
        changed[:, 0] += 3.0
        other = motion(objects, changed, agent_xy, points, scores)
    assert torch.allclose(base.trajs_rel, same.trajs_rel, atol=1e-5)
    assert not torch.allclose(base.trajs_rel, other.trajs_rel, atol=1e-4)
    with pytest.raises(ValueError, match="map_scores"):
        motion(objects, elements, agent_xy, points)


def test_motion_map_attention_per_agent_equals_one_query_at_a_time():
    """The K modes share their agent's keys; batching them must not mix queries."""
    motion = _model().motion
    b, q, m, d = 2, 16, 8, 32
    queries, elements = torch.randn(b, q * motion.k, d), torch.randn(b, m, d)
    agent_xy, points, scores = torch.rand(b, q, 2), torch.rand(b, m, 20, 2), torch.rand(b, m)
    with torch.no_grad():
        batched = motion.near_map(queries, elements, agent_xy, points, scores)
        alone = []
        for i in range(q * motion.k):
            agent = i // motion.k
            single = motion.near_map(queries[:, agent * motion.k:(agent + 1) * motion.k], elements,
                                     agent_xy[:, agent:agent + 1], points, scores)
            alone.append(single[:, i % motion.k:i % motion.k + 1])
    assert torch.allclose(batched, torch.cat(alone, 1), atol=1e-5)


def test_planning_keys_a_map_element_by_its_point_nearest_the_ego_as_vad():
    """VAD's ego_map_pos_mlp: only the nearest point places a map key (its own MLP); the polyline
    variant reads every point."""
    batch = toy_batch(1)
    agents, xy = torch.randn(1, 16, 32), torch.rand(1, 16, 2)
    elements = torch.randn(1, 8, 32)
    points = torch.linspace(0.55, 0.95, 20)[None, None, :, None].expand(1, 8, 20, 2).clone()  # point 0 nearest the ego
    far = points.clone()
    # element 0 alone changes (a shift shared by every key would not move the softmax)
    far[:, 0, -1] = torch.tensor([0.1, 0.9])  # its last point moves, still farther from the ego than point 0
    near = points.clone()
    near[:, 0, 0] = torch.tensor([0.52, 0.5])

    def plan(model, pts):
        with torch.no_grad():
            return model.planning(agents, xy, elements, pts, batch.inputs.command, batch.inputs.ego_status.float()).plan

    vad = _model()
    assert vad.planning.map_keys == "nearest_point" and not hasattr(vad.planning, "polyline")
    assert torch.equal(plan(vad, points), plan(vad, far))
    assert not torch.allclose(plan(vad, points), plan(vad, near), atol=1e-5)
    ours = _model(planning_map_keys="polyline")
    assert not torch.allclose(plan(ours, points), plan(ours, far), atol=1e-5)
    with pytest.raises(ValueError, match="planning_map_keys is 'nope'"):
        with_changes(model_preset("smoke"), planning_map_keys="nope")


def test_a_run_saved_before_planning_map_keys_loads_with_the_polyline_keys_it_was_trained_with():
    from causalvad.config import to_dict
    from causalvad.engine.run_config import run_preset, saved_run_config

    saved = to_dict(run_preset("nano"))
    assert saved["model"]["planning_map_keys"] == "nearest_point"
    assert saved_run_config(saved).model.planning_map_keys == "nearest_point"
    del saved["model"]["planning_map_keys"]
    assert saved_run_config(saved).model.planning_map_keys == "polyline"
    saved["model"]["planning_map_keys"] = "polyline"
    assert saved_run_config(saved).model.planning_map_keys == "polyline"
