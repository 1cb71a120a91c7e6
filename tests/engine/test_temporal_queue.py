"""VAD's temporal training queue (engine/temporal_queue.py) and the raster encoder's temporal fusion.

Store used throughout: scene A of 4 frames (store indices 0..3), scene B of 3 (4..6); each frame's
raster is constant and equal to its store index, so a BEV encoder call says which frames it read.
"""

import math

import numpy as np
import pytest
import torch
from sample_factory import make_sample

from causalvad.engine.run_config import run_preset
from causalvad.data.batch import collate
from causalvad.data.store import StoreWriter, open_store
from causalvad.engine.build import build_model
from causalvad.engine.config import TrainConfig, check_train_config, train_preset
from causalvad.engine.inference import predict
from causalvad.engine.temporal_queue import TemporalQueue, history_table
from causalvad.model.bev_embedding import align_previous_bev
from causalvad.model.vad import VAD

SCENES = ["A"] * 4 + ["B"] * 3
SPEED = 4.0


def _frames(images: bool = False, marker_raster: bool = True):
    """Frames moving along +y (global) at SPEED, with the CAN-bus motion the world writes:
    [0:2] the translation since the previous key frame (0 at a scene start), [16] the yaw."""
    samples = []
    for i, scene in enumerate(SCENES):
        first = i == 0 or SCENES[i - 1] != scene
        s = make_sample(i, scene=scene, speed=SPEED, images=images)
        can = s.can_bus.copy()
        can[0:2] = (0.0, 0.0) if first else (0.0, SPEED * 0.5)
        can[16] = math.pi / 2
        raster = np.full((3, 100, 100), float(i), dtype=np.float32) if marker_raster else s.raster
        samples.append(s.replace(can_bus=can, raster=raster))
    return samples


def _store(root, split="train", samples=None):
    samples = samples if samples is not None else _frames()
    writer = StoreWriter(root, split, {"test": True}, num_shards=2)
    writer.write_shard(0, samples[:3])  # scene A spans both shards
    writer.write_shard(1, samples[3:])
    writer.finish()
    return open_store(root, split)


def test_history_table_stays_in_its_scene_and_is_right_aligned():
    table = history_table(np.array(SCENES), 3)
    assert table.tolist() == [[-1, -1], [-1, 0], [0, 1], [1, 2], [-1, -1], [-1, 4], [4, 5]]
    assert history_table(np.array(SCENES), 1).shape == (7, 0)
    assert history_table(np.array(SCENES), 5)[3].tolist() == [-1, 0, 1, 2]
    with pytest.raises(ValueError, match="go back in time"):
        history_table(np.array(SCENES), 3, np.array([0.0, 0.5, 0.4, 1.0, 0.0, 0.5, 1.0]))


def test_frame_index_reads_scenes_without_decoding_shards(tmp_path, monkeypatch):
    import causalvad.data.store as store_module

    store = _store(tmp_path)

    def no_decoding(arrays):
        raise AssertionError("a shard was decoded")

    monkeypatch.setattr(store_module, "_unpack", no_decoding)
    scenes, stamps = store.frame_index()
    assert scenes.tolist() == SCENES and stamps.tolist() == [0.5 * i for i in range(7)]
    assert store.scene_starts().tolist() == [True, False, False, False, True, False, False]


def test_queue_length_is_checked_and_presets_set_it():
    with pytest.raises(ValueError, match="train.queue_length"):
        check_train_config(TrainConfig(queue_length=0))
    assert train_preset("tiny").queue_length == 3  # VAD-tiny's queue_length
    assert run_preset("smoke", ["train.queue_length=2"]).train.queue_length == 2


def test_raster_is_temporal_only_when_asked():
    assert not build_model(run_preset("smoke")).temporal
    assert build_model(run_preset("smoke", ["model.raster_temporal=true"])).temporal
    assert build_model(run_preset("smoke", ["model.bev_encoder=camera"])).temporal


class _Recorder:
    """Wraps VAD.encode_bev: per call, whether gradients were on, the frames it read (raster
    marker), their scene_start, the previous BEV it got and the BEV it made."""

    def __init__(self):
        self.calls = []
        self.inner = VAD.encode_bev

    def __call__(self, model, inputs, prev_bev):
        bev = self.inner(model, inputs, prev_bev)
        self.calls.append({"grad": torch.is_grad_enabled(), "training": model.bev_encoder.training,
                           "frames": inputs.raster[:, 0, 0, 0].round().long().tolist(),
                           "scene_start": inputs.scene_start.tolist(),
                           "prev": None if prev_bev is None else prev_bev.detach().clone(), "bev": bev.detach().clone()})
        return bev


def test_training_feeds_each_frame_the_bev_chained_over_its_own_scene(tmp_path, monkeypatch):
    """Train 7 steps of batch 2 with queue_length 3. At every step, per queue position (oldest
    first), one history call reads exactly the frames at that position of the batch's samples
    (the frames just before each in its own scene; none at a scene start), in eval mode and
    without gradient, each getting its sample's BEV from the position before (scene_start where it
    is the oldest). The training forward (train mode, with gradient) gets the newest history BEV,
    and scene_start exactly where a frame has no history."""
    from causalvad.engine.train import train

    _store(tmp_path / "store")
    recorder = _Recorder()
    monkeypatch.setattr(VAD, "encode_bev", lambda model, inputs, prev_bev: recorder(model, inputs, prev_bev))
    cfg = run_preset("smoke", ["train.max_steps=7", "train.batch_size=2", "train.threads=1", "train.queue_length=3",
                               "model.raster_temporal=true", "train.checkpoint_every_steps=100"])
    train(cfg, tmp_path / "store", tmp_path / "run", progress=False)
    table = history_table(np.array(SCENES), 3)
    steps, pending = [], []
    for call in recorder.calls:
        if call["grad"]:
            steps.append((pending, call))
            pending = []
        else:
            pending.append(call)
    assert len(steps) == 7 and not pending
    lengths_seen = set()
    for history_calls, current in steps:
        frames = current["frames"]
        assert current["training"] and all(not c["training"] for c in history_calls)
        for i in frames:
            assert all(SCENES[j] == SCENES[i] and i - 2 <= j < i for j in table[i] if j >= 0)
            lengths_seen.add(int((table[i] >= 0).sum()))
        positions = [[r for r, i in enumerate(frames) if table[i, k] >= 0] for k in range(2)]
        positions = [rows for rows in positions if rows]
        assert [c["frames"] for c in history_calls] == [[int(table[frames[r], k]) for r in rows]
                                                        for k, rows in zip(range(2 - len(positions), 2), positions)]
        last_bev = {}  # batch row -> its newest history BEV so far
        for call, rows in zip(history_calls, positions):
            for slot, r in enumerate(rows):
                assert call["scene_start"][slot] == (r not in last_bev)
                if r in last_bev:
                    assert torch.equal(call["prev"][slot], last_bev[r])
                last_bev[r] = call["bev"][slot]
        assert current["scene_start"] == [r not in last_bev for r in range(len(frames))]
        assert current["scene_start"] == [bool(table[i, -1] < 0) for i in frames]
        for r, bev in last_bev.items():
            assert torch.equal(current["prev"][r], bev)
    assert lengths_seen == {0, 1, 2}  # scene starts, second frames and full queues were all trained on


def _randomised_raster_fusion(model):
    """The fusion conv starts at zero (a fresh model is the single-frame one); give it weights so
    that the previous BEV changes the result."""
    with torch.no_grad():
        torch.manual_seed(1)
        model.bev_encoder.fuse.weight.normal_(0.0, 0.2)
        model.bev_encoder.fuse.bias.normal_(0.0, 0.2)


class _BevLog(torch.nn.Module):
    """What engine/inference.predict hands the model, frame by frame: the BEV each frame built."""

    temporal = True

    def __init__(self, inner):
        super().__init__()
        self.inner, self.bevs = inner, []

    def forward(self, inputs, prev_bev=None):
        out = self.inner(inputs, prev_bev=prev_bev)
        self.bevs.append(out.bev.clone())
        return out


def _in_store_order(bevs, store, lanes: int = 8):
    """predict's per-call BEVs (it runs a temporal model's scenes side by side in ``lanes``) -> (N,HW,D) in store order."""
    from causalvad.engine.inference import scene_lanes

    frames = torch.as_tensor(np.concatenate([f for _, f in scene_lanes(store.scene_starts(), lanes)]))
    logged = torch.cat(bevs)
    out = torch.empty_like(logged)
    out[frames] = logged
    return out


@pytest.mark.parametrize("encoder", ["raster", "camera"])
def test_queue_bev_matches_frame_by_frame_inference(tmp_path, encoder):
    """The equivalence, stated precisely. With queue_length L the queue gives frame t the BEV
    chained over frames max(scene start, t-L+1) .. t-1, the oldest with no previous BEV;
    frame-by-frame inference chains from the scene start. So (1) for t <= scene start + L-1 the
    training forward of t (in eval mode) is inference's, exactly up to batching round-off; (2) for
    later t it is inference's over a store that starts the scene at t-L+1."""
    overrides = ["model.raster_temporal=true"] if encoder == "raster" else ["model.bev_encoder=camera"]
    cfg = run_preset("smoke", overrides)
    torch.manual_seed(0)
    model = build_model(cfg)
    if encoder == "raster":
        _randomised_raster_fusion(model)
    frames = _frames(images=encoder == "camera", marker_raster=False)
    store = _store(tmp_path / "full", samples=frames)

    model.eval()
    log = _BevLog(model)
    predict(log, store, progress=False)
    inference = _in_store_order(log.bevs, store)  # (7,HW,D)
    model.train()  # the queue must run its history in eval mode and give the mode back
    modes = [m.training for m in model.modules()]

    queue = TemporalQueue(store, 3, model)
    every = list(range(len(store)))
    inputs, prev = queue.prepare(model, every, collate([store[i] for i in every]).inputs)
    assert [m.training for m in model.modules()] == modes
    assert inputs.scene_start.tolist() == [True, False, False, False, True, False, False]
    model.eval()
    with torch.no_grad():
        trained = model(inputs, prev_bev=prev).bev
    in_reach = [0, 1, 2, 4, 5, 6]  # within L-1 = 2 frames of their scene start
    for t in in_reach:
        assert torch.allclose(trained[t], inference[t], atol=1e-5, rtol=1e-5), t
        if not inputs.scene_start[t]:
            assert torch.allclose(prev[t], inference[t - 1], atol=1e-5, rtol=1e-5), t
    assert not torch.allclose(prev[1], torch.zeros_like(prev[1]))
    assert not torch.allclose(trained[3], inference[3], atol=1e-4)  # truncated history: VAD's train/test gap

    # (2) frame 3 equals inference over a store whose scene A starts at frame 1 (= t - L + 1)
    later = _store(tmp_path / "later", samples=frames[1:4] + frames[4:])
    log.bevs.clear()
    predict(log, later, progress=False)
    assert torch.allclose(trained[3], _in_store_order(log.bevs, later)[2], atol=1e-5, rtol=1e-5)

    # one frame at a time gives the same as the mixed-history batch above
    for t in every:
        one_inputs, one_prev = queue.prepare(model, [t], collate([store[t]]).inputs)
        with torch.no_grad():
            one = model(one_inputs, prev_bev=one_prev).bev[0]
        assert (one_prev is None) == (t in (0, 4))
        assert torch.allclose(one, trained[t], atol=1e-5, rtol=1e-5), t


def test_an_inert_queue_reads_nothing(tmp_path):
    store = _store(tmp_path / "s")
    model = build_model(run_preset("smoke"))  # raster without temporal fusion
    inputs = collate([store[2]]).inputs
    out, prev = TemporalQueue(store, 3, model).prepare(model, [2], inputs)
    assert prev is None and out is inputs
    temporal = build_model(run_preset("smoke", ["model.raster_temporal=true"]))
    out, prev = TemporalQueue(store, 1, temporal).prepare(temporal, [2], inputs)
    assert prev is None and out is inputs


def test_raster_without_previous_bev_is_exact():
    """scene_start=True with any previous BEV gives bit for bit the prev_bev=None result; a fresh
    fusion conv (zero) too; a trained one changes the BEV."""
    model = build_model(run_preset("smoke", ["model.raster_temporal=true"])).eval()
    enc = model.bev_encoder
    raster, can = torch.rand(2, 3, 100, 100), torch.zeros(2, 18)
    prev = torch.randn(2, enc.cfg.bev_h * enc.cfg.bev_w, enc.cfg.embed_dim)
    with torch.no_grad():
        alone = enc(raster, can)
        assert torch.equal(enc(raster, can, prev, torch.tensor([True, True])), alone)
        assert torch.equal(enc(raster, can, prev, torch.tensor([False, False])), alone)  # zero-initialised fusion
        _randomised_raster_fusion(model)
        mixed = enc(raster, can, prev, torch.tensor([True, False]))
        assert torch.equal(mixed[0], enc(raster, can)[0])
        assert not torch.allclose(mixed[1], alone[1])


def test_raster_warp_moves_the_previous_bev_by_the_ego_translation():
    """A BEV cell 'lit' in the previous frame lands where the ego motion puts it: one cell forward
    moves it one row back, one cell to the right one column left, a 90 degree left turn puts what
    was ahead to the right."""
    h, w, d = 20, 10, 4
    cell_y, cell_x = 60.0 / h, 30.0 / w
    prev = torch.zeros(1, h * w, d)
    r0, c0 = 12, 6
    prev[0, r0 * w + c0] = torch.arange(1.0, d + 1)

    def lit(can):
        out = align_previous_bev(prev, can[None], h, w)[0].view(h, w, d)
        hits = (out.abs().sum(-1) > 1e-6).nonzero().tolist()
        return hits, out

    for yaw in (0.0, math.pi / 2, 2.0):
        forward = torch.tensor([math.cos(yaw), math.sin(yaw)])
        right = torch.tensor([math.sin(yaw), -math.cos(yaw)])
        can = torch.zeros(18)
        can[16] = yaw
        can[0:2] = forward * cell_y  # one cell forward (global frame)
        hits, out = lit(can)
        assert hits == [[r0 - 1, c0]], (yaw, hits)
        assert torch.allclose(out[r0 - 1, c0], torch.arange(1.0, d + 1), atol=1e-5)
        can[0:2] = right * cell_x * 2  # two cells to the right
        assert lit(can)[0] == [[r0, c0 - 2]], yaw
    # a left turn of 90 degrees on the spot (square 3 m cells): what was at (x, y) = (1.5, 7.5) m
    # ahead is now at (7.5, -1.5): the old forward axis is the new right axis
    can = torch.zeros(18)
    can[16] = math.pi / 2
    can[17] = 90.0  # yaw change since the previous key frame, degrees
    prev[:] = 0.0
    prev[0, 12 * w + 5] = torch.arange(1.0, d + 1)  # row 12: y = 7.5 m; column 5: x = 1.5 m
    hits, out = lit(can)
    assert hits == [[9, 7]]  # row 9: y = -1.5 m; column 7: x = 7.5 m
    assert torch.allclose(out[9, 7], torch.arange(1.0, d + 1), atol=1e-5)


def test_the_val_pass_uses_the_queue_too(tmp_path):
    """evaluate_loss gives a temporal model the same queued previous BEV as training."""
    from causalvad.engine.train import evaluate_loss

    store = _store(tmp_path / "s", split="val", samples=_frames(marker_raster=False))
    torch.manual_seed(0)
    queued = run_preset("smoke", ["model.raster_temporal=true", "train.queue_length=3"])
    model = build_model(queued)
    _randomised_raster_fusion(model)
    with_queue = evaluate_loss(model, store, queued, "cpu")
    without = evaluate_loss(model, store, run_preset("smoke", ["model.raster_temporal=true", "train.queue_length=1"]), "cpu")
    assert model.training
    assert with_queue.keys() == without.keys() and with_queue["val/plan_l2"] != without["val/plan_l2"]
