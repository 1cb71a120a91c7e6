"""The report's figures: each writes a readable PNG from hand-made inputs and names bad inputs."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
from sample_factory import make_sample

from causalvad.viz.curves import plot_robustness, plot_training_curves, read_log
from causalvad.viz.figures import box_corners, mean_l2_to_expert, plot_attention, plot_plans
from causalvad.viz.style import method_color
from causalvad.viz.tsne import plot_tsne

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_png(path, expected):
    assert path == expected
    data = expected.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 5000
    # Atomic write: no temp file left beside it.
    assert [p.name for p in expected.parent.iterdir() if p.name.endswith(".tmp")] == []


def turning_sample(index: int):
    sample = make_sample(index=index, n_boxes=4, n_map=3)
    t = np.arange(1, 7) * 0.5
    future = np.stack([0.4 * t ** 2, 5.0 * t], axis=1)  # drifts right by 3.6 m -> command right
    return sample.replace(ego_future=future, command=0)


# ----------------------------------------------------------------------------------- geometry helper

def test_box_corners_follow_heading():
    # A car driving along +y (yaw pi/2), length 4 m along the heading, width 2 m across it.
    corners = box_corners(np.array([1.0, 2.0, 0.0, 2.0, 4.0, 1.5, math.pi / 2]))
    assert np.allclose(corners.min(axis=0), [0.0, 0.0])
    assert np.allclose(corners.max(axis=0), [2.0, 4.0])
    # The first corner is front-left of the car: ahead (+y) and to its left (-x).
    assert np.allclose(corners[0], [0.0, 4.0])


def test_known_methods_keep_their_colour_and_others_differ():
    assert method_color("VAD") != method_color("CausalVAD")
    order = ["VAD", "mine", "theirs"]
    assert method_color("mine", order) != method_color("theirs", order)


# ----------------------------------------------------------------------------------- plans

def test_legend_l2_counts_only_valid_steps():
    expert = np.zeros((6, 2))
    plan = np.zeros((6, 2))
    plan[:, 0] = [3, 4, 0, 0, 0, 100]  # step 1 off by 3 m, step 2 by 4 m, the masked last step by 100 m
    plan[1] = [0, 4]
    mask = np.array([1, 1, 1, 1, 1, 0], bool)
    assert mean_l2_to_expert(plan, expert, mask) == pytest.approx((3 + 4) / 5)
    assert math.isnan(mean_l2_to_expert(plan, expert, np.zeros(6, bool)))


@pytest.mark.parametrize("layout", ["side_by_side", "overlay"])
def test_plot_plans_writes_png(tmp_path, layout):
    samples = [make_sample(0), turning_sample(1)]
    expert = np.stack([s.ego_future for s in samples])
    plans = {"VAD": expert + 0.8, "CausalVAD": expert + 0.2}
    out = tmp_path / "figs" / f"plans_{layout}.png"
    assert_png(plot_plans(samples, plans, out, titles=["straight road", "turn"], layout=layout), out)


def test_plot_plans_rejects_mismatched_counts(tmp_path):
    samples = [make_sample(0), make_sample(1)]
    with pytest.raises(ValueError, match=r"plans\['VAD'\] has shape \(3, 6, 2\), expected \(2, 6, 2\)"):
        plot_plans(samples, {"VAD": np.zeros((3, 6, 2))}, tmp_path / "p.png")
    with pytest.raises(ValueError, match="1 titles for 2 samples"):
        plot_plans(samples, {"VAD": np.zeros((2, 6, 2))}, tmp_path / "p.png", titles=["one"])
    with pytest.raises(ValueError, match="NaN"):
        plot_plans(samples, {"VAD": np.full((2, 6, 2), np.nan)}, tmp_path / "p.png")
    with pytest.raises(ValueError, match=r"\.png"):
        plot_plans(samples, {"VAD": np.zeros((2, 6, 2))}, tmp_path / "p.jpg")
    assert not (tmp_path / "p.png").exists()


# ----------------------------------------------------------------------------------- attention

def test_plot_attention_writes_png(tmp_path):
    sample = make_sample(0, n_boxes=4, n_map=3)
    q, m = 10, 4
    rng = np.random.default_rng(0)
    boxes = np.zeros((q, 7))
    boxes[:, :2] = rng.uniform([-12, -25], [12, 25], (q, 2))
    boxes[:, 3:6] = [1.9, 4.5, 1.6]
    boxes[:, 6] = rng.uniform(0, 2 * np.pi, q)
    agent_w = rng.random(q)
    agent_w /= agent_w.sum()
    lines = np.zeros((m, 20, 2))
    for i in range(m):
        lines[i, :, 0] = -6 + 4 * i
        lines[i, :, 1] = np.linspace(-30, 30, 20)
    out = tmp_path / "attention.png"
    written = plot_attention(sample, agent_w, boxes, rng.random(q), np.array([0.1, 0.6, 0.2, 0.1]), lines, out,
                             title="cf: occluded pedestrian")
    assert_png(written, out)


def test_plot_attention_draws_empty_predictions(tmp_path):
    out = tmp_path / "empty.png"
    assert_png(plot_attention(make_sample(0), np.zeros(0), np.zeros((0, 7)), np.zeros(0), np.zeros(0),
                              np.zeros((0, 20, 2)), out), out)


def test_plot_attention_rejects_mismatched_lengths(tmp_path):
    sample = make_sample(0)
    with pytest.raises(ValueError, match=r"det_boxes has shape \(4, 7\), expected \(5, 7\)"):
        plot_attention(sample, np.ones(5), np.zeros((4, 7)), np.ones(5), np.ones(2), np.zeros((2, 20, 2)), tmp_path / "a.png")
    with pytest.raises(ValueError, match=r"map_polylines has shape \(3, 20, 2\), expected \(2, 20, 2\)"):
        plot_attention(sample, np.ones(4), np.zeros((4, 7)), np.ones(4), np.ones(2), np.zeros((3, 20, 2)), tmp_path / "a.png")
    with pytest.raises(ValueError, match=">= 0"):
        plot_attention(sample, -np.ones(4), np.zeros((4, 7)), np.ones(4), np.ones(2), np.zeros((2, 20, 2)), tmp_path / "a.png")


# ----------------------------------------------------------------------------------- t-SNE

def test_plot_tsne_writes_png_and_subsamples(tmp_path):
    rng = np.random.default_rng(0)
    n, d = 60, 16
    commands = rng.integers(0, 3, n)
    centres = rng.normal(0, 4, (3, d))
    queries = {"VAD": rng.normal(0, 1, (n, d)), "CausalVAD": centres[commands] + rng.normal(0, 1, (n, d))}
    out = tmp_path / "tsne.png"
    assert_png(plot_tsne(queries, commands, out, seed=0, max_points=40), out)
    again = plot_tsne(queries, commands, tmp_path / "again.png", seed=0, max_points=40)
    assert again.read_bytes() == out.read_bytes()  # same seed, same subsample and layout


def test_plot_tsne_rejects_mismatched_lengths(tmp_path):
    with pytest.raises(ValueError, match=r"ego_queries\['CausalVAD'\] has shape \(9, 8\), expected \(10, N\)"):
        plot_tsne({"VAD": np.zeros((10, 8)), "CausalVAD": np.zeros((9, 8))}, np.zeros(10, int), tmp_path / "t.png")
    with pytest.raises(ValueError, match="outside 0..2"):
        plot_tsne({"VAD": np.zeros((10, 8))}, np.full(10, 3), tmp_path / "t.png")


# ----------------------------------------------------------------------------------- training curves

def write_log(path, records, tail=""):
    path.write_text("".join(json.dumps(r) + "\n" for r in records) + tail)
    return path


def test_plot_training_curves_writes_png(tmp_path):
    vad = write_log(tmp_path / "vad.jsonl",
                    [{"step": s, "loss/total": 10.0 / s, "loss/plan_imitation": 1.0 / s} for s in range(1, 41)]
                    + [{"step": 20, "epoch": 1, "val/plan_l2": 2.0}, {"step": 40, "epoch": 2, "val/plan_l2": 1.5}])
    causal = write_log(tmp_path / "causal.jsonl", [{"step": s, "loss/total": 8.0 / s} for s in range(1, 41)],
                       tail='{"step": 41, "loss/to')  # a record still being written
    out = tmp_path / "curves.png"
    assert_png(plot_training_curves({"VAD": vad, "CausalVAD": causal}, out), out)


def test_read_log_keeps_last_record_of_a_step_and_names_bad_lines(tmp_path):
    log = write_log(tmp_path / "log.jsonl", [{"step": 1, "loss/total": 3.0}, {"step": 2, "loss/total": 2.0}],
                    tail='{"step": 3, "lo')
    assert [r["step"] for r in read_log(log)] == [1, 2]
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"step": 1, "loss/total": 3.0}\nnot json\n{"step": 2}\n')
    with pytest.raises(ValueError, match=r"bad\.jsonl' line 2: not JSON"):
        read_log(bad)
    nostep = write_log(tmp_path / "nostep.jsonl", [{"loss/total": 1.0}])
    with pytest.raises(ValueError, match="line 1: expected an object with a numeric 'step'"):
        read_log(nostep)
    with pytest.raises(ValueError, match="no such file"):
        read_log(tmp_path / "missing.jsonl")
    with pytest.raises(ValueError, match="holds any of the keys"):
        plot_training_curves({"run": write_log(tmp_path / "other.jsonl", [{"step": 1, "lr": 0.1}])}, tmp_path / "c.png")


# ----------------------------------------------------------------------------------- robustness

def test_plot_robustness_writes_png_with_missing_values(tmp_path):
    table = {"VAD": {"x0.0": 1.2, "x0.5": 0.9, "x1.5": 1.1, "100 m/s": 4.0},
             "CausalVAD": {"x0.0": 0.8, "x0.5": 0.7, "x1.5": 0.75, "100 m/s": float("nan")},
             "constant-velocity": {"x0.0": 2.0}}
    out = tmp_path / "robust.png"
    assert_png(plot_robustness(table, out, "ego-velocity scale", "L2 avg (m)", title="reliance on ego status"), out)


def test_plot_robustness_rejects_bad_tables(tmp_path):
    with pytest.raises(ValueError, match="table is empty"):
        plot_robustness({}, tmp_path / "r.png", "x", "y")
    with pytest.raises(ValueError, match=r"table\['VAD'\]\['x0.0'\] is 'high', expected a number"):
        plot_robustness({"VAD": {"x0.0": "high"}}, tmp_path / "r.png", "x", "y")
    with pytest.raises(ValueError, match=r"table\['VAD'\] is float"):
        plot_robustness({"VAD": 1.0}, tmp_path / "r.png", "x", "y")
    assert not os.path.exists(tmp_path / "r.png")


def test_a_log_axis_is_labelled_in_plain_numbers():
    from causalvad.viz.axes import plain_number, readable_log_axis
    from causalvad.viz.style import new_figure

    assert [plain_number(v) for v in (38.0, 0.05, 20000.0, 1.0)] == ["38", "0.05", "20000", "1"]
    fig = new_figure(3, 3)
    ax = fig.subplots()
    ax.plot([1, 2, 3], [0.8, 4.0, 38.0])
    ax.set_yscale("log")
    readable_log_axis(ax)
    fig.canvas.draw()
    labels = [t.get_text() for t in ax.get_yticklabels(minor=False) + ax.get_yticklabels(minor=True) if t.get_text()]
    assert {"1", "2", "5", "10", "20"} <= set(labels)
    assert not any(c in "".join(labels) for c in "×^$")  # no "3.8×10¹"


def test_one_tall_bar_is_clipped_and_marked_and_the_rest_stay_readable():
    from causalvad.viz.axes import bar_cap
    from causalvad.viz.curves import robustness_axes
    from causalvad.viz.style import new_figure

    assert bar_cap([1.0, 2.0, 40.0]) == pytest.approx(10.0)  # 5x the median bar
    assert bar_cap([0.7, 0.8, 1.0, 24.0, 30.0]) == pytest.approx(5.0)  # two tall bars of one category: both clipped
    assert bar_cap([1.0, 2.0, 5.0]) is None and bar_cap([1.0, 40.0]) is None and bar_cap([1.0, float("nan"), 9.0]) is None
    fig = new_figure(1, 1)
    ax = robustness_axes(fig, {"VAD": {"x0": 40.0, "x1": 1.0}, "CausalVAD": {"x0": 2.0, "x1": 1.5}}, "ego velocity", "L2 (m)")
    assert ax.get_ylim()[1] == pytest.approx(8.75 * 1.25)  # median of 1, 1.5, 2, 40 is 1.75
    assert max(p.get_height() for p in ax.patches) == pytest.approx(8.75)
    assert any(t.get_text() == "▲ 40.00" for t in ax.texts) and "clipped at 8.75" in ax.get_ylabel()
    fig.canvas.draw()
    legend, box = ax.get_legend().get_window_extent(), ax.get_window_extent()
    assert legend.x0 >= box.x1  # beside the bars, not over them

