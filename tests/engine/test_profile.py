"""`causalvad profile --device --amp` and `train.amp` (engine/profile.py, engine/precision.py), on CPU:
bf16 autocast runs there, so the GPU check's code paths are exercised without a GPU."""

import json

import pytest
import torch

from causalvad.cli import main
from causalvad.engine.run_config import run_preset
from causalvad.engine.config import TrainConfig, check_train_config
from causalvad.engine.precision import autocast
from causalvad.engine.profile import profile


def test_profile_bf16_on_cpu_gives_latency_and_fps_for_both_models():
    result = profile(run_preset("smoke"), repeats=1, amp="bf16", warmup=0)
    assert result["amp"] == "bf16" and result["device"] == "cpu"
    for name in ("VAD", "CausalVAD"):
        entry = result[name]
        assert entry["latency_ms"] > 0 and entry["fps"] == pytest.approx(1000.0 / entry["latency_ms"])
        assert "peak_memory_mib" not in entry  # CUDA only
    assert result["overhead"]["parameters"] > 0


def test_profile_cli_json_and_bad_options(capsys):
    assert main(["profile", "--preset", "smoke", "--repeats", "1", "--amp", "bf16", "--json", "--threads", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["amp"] == "bf16"
    assert main(["profile", "--preset", "smoke", "--repeats", "0"]) == 1
    assert "--repeats is 0" in capsys.readouterr().err
    assert main(["profile", "--preset", "smoke", "--device", "tpu"]) == 1
    assert "--device" in capsys.readouterr().err
    if not torch.cuda.is_available():
        assert main(["profile", "--preset", "smoke", "--device", "cuda"]) == 1
        assert "no CUDA device" in capsys.readouterr().err


def test_autocast_bf16_runs_matmuls_in_bf16_and_none_leaves_fp32():
    a = torch.ones(4, 4)
    with autocast("cpu", "bf16"):
        assert (a @ a).dtype == torch.bfloat16
    with autocast("cpu", "none"):
        assert (a @ a).dtype == torch.float32
    with pytest.raises(ValueError, match="amp"):
        autocast("cpu", "fp8")


def test_train_amp_is_checked():
    check_train_config(TrainConfig(amp="bf16"))
    with pytest.raises(ValueError, match="train.amp"):
        check_train_config(TrainConfig(amp="fp16"))


def test_train_amp_bf16_trains_on_cpu(tmp_path):
    from sample_factory import make_sample

    from causalvad.data.store import StoreWriter
    from causalvad.engine.train import train

    writer = StoreWriter(tmp_path / "store", "train", {"test": True}, num_shards=1)
    writer.write_shard(0, [make_sample(i, scene="train-0", speed=2.0 + i) for i in range(4)])
    writer.finish()
    cfg = run_preset("smoke", ["train.max_steps=2", "train.batch_size=2", "train.threads=1", "train.amp=bf16"])
    summary = train(cfg, tmp_path / "store", tmp_path / "run", progress=False)
    assert summary["steps"] == 2
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert log and all(torch.isfinite(torch.tensor(r["loss/total"])) for r in log)
    assert "amp: bf16" in (tmp_path / "run" / "config.yaml").read_text()


def test_bf16_on_a_cpu_without_native_bf16_warns_once(monkeypatch, caplog):
    import causalvad.engine.precision as precision

    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: False)
    monkeypatch.setattr(precision, "_warned", [])
    with caplog.at_level("WARNING", logger="causalvad.engine.precision"):
        for _ in range(3):
            with precision.autocast("cpu", "bf16"):
                pass
    assert sum("without native bfloat16" in r.message for r in caplog.records) == 1
