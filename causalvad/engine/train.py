"""The training loop: single process or torchrun DDP, resumable bit for bit.

Data order depends only on (seed, epoch) through DistributedSampler; the torch RNG state (the
dropout masks) is saved in every checkpoint; so ``--resume`` from ``last.pt`` replays exactly
what an uninterrupted run would have done. A temporal model (``VAD.temporal``) trains with VAD's
queue: each frame gets the previous BEV chained without gradient over the ``train.queue_length``-1
frames before it in its scene (engine/temporal_queue.py).
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from causalvad.atomic import atomic_write_text
from causalvad.config import save_yaml, to_dict
from causalvad.data.batch import collate
from causalvad.data.dataset import sequential_batches
from causalvad.data.fingerprint import world_record
from causalvad.data.store import open_store, remove_stale_temps
from causalvad.engine.build import build_model, loss_function, parameter_groups
from causalvad.engine.checkpoint import epoch_checkpoint_name, load_model_state, save_checkpoint
from causalvad.engine.config import check_train_config
from causalvad.engine.ego_dropout import drop_ego_status, ego_dropout_mask
from causalvad.engine.keyframe_weight import keyframe_weights
from causalvad.engine.pair_mix import check_resumed_pairs, mix_pairs
from causalvad.engine.precision import autocast
from causalvad.engine.resume import check_resumed_dictionary, decide_resume, prepare_dictionary
from causalvad.engine.run_config import RunConfig
from causalvad.engine.schedule import lr_factor
from causalvad.engine.selection import SELECTED_NAME, IndexSampler, prepare_selection
from causalvad.engine.temporal_queue import TemporalQueue
from causalvad.errors import NonFiniteLossError, PeerLostError
from causalvad.jsonfile import dumps, write_json


@dataclass
class DistInfo:
    rank: int = 0
    world_size: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0


#: How long one collective (DDP's gradient all-reduce, the final all-gather) may wait for a peer
#: before this process stops with an error instead of hanging (torch's own default is 30 min for
#: gloo and may be unbounded for nccl). Override in seconds with CAUSALVAD_DIST_TIMEOUT_S.
DIST_TIMEOUT_S = 300.0

#: Fault-injection hook, for the test suite only: "RANK:STEP" makes that torchrun rank exit
#: (status 13, no cleanup, as a killed process) right after its optimiser update of step STEP
#: (counted from 1). Read once when training starts; unset, nothing is installed in the loop.
FAULT_KILL_ENV = "CAUSALVAD_FAULT_KILL_RANK_AT_STEP"


def dist_timeout() -> datetime.timedelta:
    raw = os.environ.get("CAUSALVAD_DIST_TIMEOUT_S")
    if raw is None:
        return datetime.timedelta(seconds=DIST_TIMEOUT_S)
    try:
        seconds = float(raw)
    except ValueError:
        seconds = math.nan
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"CAUSALVAD_DIST_TIMEOUT_S={raw!r}: expected a positive number of seconds")
    return datetime.timedelta(seconds=seconds)


def _install_fault_hook(optimizer, rank: int, first_step: int) -> None:
    """Test-only fault injection (see FAULT_KILL_ENV); does nothing when the variable is unset."""
    raw = os.environ.get(FAULT_KILL_ENV)
    if not raw:
        return
    try:
        kill_rank, kill_step = (int(part) for part in raw.split(":"))
    except ValueError:
        raise ValueError(f"{FAULT_KILL_ENV}={raw!r}: expected RANK:STEP, two integers") from None
    if rank != kill_rank:
        return
    done = [first_step]

    def hook(*_):
        done[0] += 1
        if done[0] == kill_step:
            print(f"{FAULT_KILL_ENV}: rank {rank} exits at step {kill_step} (fault injection)", file=sys.stderr, flush=True)
            os._exit(13)

    optimizer.register_step_post_hook(hook)


def init_distributed(device_pref: str) -> DistInfo:
    """torchrun sets WORLD_SIZE/RANK/LOCAL_RANK; gloo on CPU, nccl on GPU. Collectives wait at most
    ``dist_timeout()`` for a peer that died or hung, then raise instead of waiting forever."""
    use_cuda = device_pref == "cuda" or (device_pref == "auto" and torch.cuda.is_available())
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size > 1:
        local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        if not dist.is_initialized():
            dist.init_process_group(backend="nccl" if use_cuda else "gloo", timeout=dist_timeout())
        device = torch.device("cuda", local_rank) if use_cuda else torch.device("cpu")
        if use_cuda:
            torch.cuda.set_device(device)
        return DistInfo(dist.get_rank(), world_size, device)
    return DistInfo(0, 1, torch.device("cuda") if use_cuda else torch.device("cpu"))


def _check_finite_outputs(outputs, step: int) -> None:
    for f in dataclasses.fields(outputs):
        value = getattr(outputs, f.name)
        if torch.is_tensor(value) and value.is_floating_point() and not torch.isfinite(value).all():
            raise NonFiniteLossError(f"model output {f.name!r} holds NaN or inf at step {step}: the weights diverged; "
                                     "training stopped (lower train.lr, or check the batch for bad values)")


def _check_finite(terms: dict, step: int) -> None:
    for name, value in terms.items():
        if not torch.isfinite(value).all():
            raise NonFiniteLossError(f"loss term {name!r} is {value.item()} at step {step}; training stopped (lower train.lr, or check the batch for bad values)")


def _param_checksum(model: torch.nn.Module) -> float:
    with torch.no_grad():
        return float(sum(p.double().abs().sum().item() * (i + 1) for i, p in enumerate(model.parameters())))


def evaluate_loss(model, store, cfg: RunConfig, device) -> dict:
    """Mean val loss terms and the mean L2 (m) of the commanded plan over valid future steps.
    A temporal model gets its previous BEV from the training queue over ``store`` (temporal_queue.py)."""
    loss_fn = loss_function(cfg)
    model.eval()
    sums: dict[str, float] = {}
    l2_sum, l2_count, batches, seen = 0.0, 0, 0, 0
    queue = TemporalQueue(store, cfg.train.queue_length, model)
    with torch.no_grad():
        for batch in sequential_batches(store, cfg.train.batch_size, limit=cfg.train.max_val_samples):
            batch = batch.to(device)
            inputs, prev_bev = queue.prepare(model, range(seen, seen + len(batch)), batch.inputs, device)
            seen += len(batch)
            outputs = model(inputs, prev_bev=prev_bev)
            for name, value in loss_fn(outputs, batch.targets).items():
                sums[name] = sums.get(name, 0.0) + float(value)
            mask = batch.targets.ego_future_mask
            dist_m = (outputs.plan - batch.targets.ego_future).norm(dim=-1)
            l2_sum += float((dist_m * mask).sum())
            l2_count += int(mask.sum())
            batches += 1
    model.train()
    result = {f"val/{k}": v / max(1, batches) for k, v in sums.items()}
    result["val/plan_l2"] = l2_sum / max(1, l2_count)
    return result


def score_holdout(model, holdout, cfg: RunConfig, device) -> dict:
    """The holdout pass (engine/selection.py): ``evaluate_loss`` over the held-out train frames, keys ``holdout/...``."""
    return {"holdout/" + k.split("/", 1)[1]: v for k, v in evaluate_loss(model, holdout, cfg, device).items()}


def _total_steps(train_cfg, steps_per_epoch: int) -> int:
    return train_cfg.max_steps if train_cfg.max_steps > 0 else train_cfg.epochs * steps_per_epoch


def planned_steps(train_cfg, train_store) -> int:
    """The optimizer steps ``train`` makes in one process on ``train_store`` (for progress shown elsewhere)."""
    indices, _, _ = prepare_selection(train_cfg, train_store)
    return _total_steps(train_cfg, len(indices) // train_cfg.batch_size)


def train(cfg: RunConfig, data_dir, out_dir, resume: bool = False, dictionary_path=None, progress: bool = True) -> dict:
    """Train ``cfg`` on ``data_dir``'s train split into ``out_dir``; returns a summary dict."""
    check_train_config(cfg.train)
    loss_fn = loss_function(cfg)
    info = init_distributed(cfg.train.device)
    out_dir = Path(out_dir)
    if cfg.train.threads > 0:
        torch.set_num_threads(cfg.train.threads)
    last_path = out_dir / "last.pt"
    # every input is checked before anything is written into the run folder
    train_store = open_store(data_dir, "train")
    val_store = open_store(data_dir, "val") if (Path(data_dir) / "val").exists() else None
    # the checkpoint protocol (engine/selection.py): with select_on=train_holdout, whole scenes of
    # train are held out of the sampler and choose selected.pt; the val pass never chooses anything
    train_indices, holdout, selection = prepare_selection(cfg.train, train_store)
    pair_record = None
    if cfg.train.pairs:  # the interventional control: a share of the frames replaced by pair arms (engine/pair_mix.py)

        train_store, train_indices, pair_record = mix_pairs(train_store, train_indices, cfg.train, data_dir)
    sampler = IndexSampler(train_indices, num_replicas=info.world_size, rank=info.rank,
                           shuffle=True, seed=cfg.train.seed, drop_last=True)
    steps_per_epoch = len(sampler) // cfg.train.batch_size
    if steps_per_epoch == 0:
        held = f" ({len(train_store) - len(train_indices)} held out by train.select_on)" if holdout is not None else ""
        raise ValueError(f"train split of {data_dir} has {len(train_indices)} training samples{held}: fewer than one batch of {cfg.train.batch_size} per process (train.batch_size)")
    total_steps = _total_steps(cfg.train, steps_per_epoch)
    cfg, dictionary, dictionary_record = prepare_dictionary(cfg, dictionary_path)
    asked_resume = resume
    resume, state = decide_resume(cfg, out_dir, resume)
    if state is not None:
        check_resumed_dictionary(state, dictionary_record, dictionary)
        if pair_record is not None or state.get("pairs") is not None:
            check_resumed_pairs(state, pair_record, last_path)

    torch.manual_seed(cfg.train.seed)
    model = build_model(cfg, dictionary, load_backbone_weights=not resume).to(info.device)  # resume: last.pt holds them
    # fused: one kernel over all parameters instead of ~10 small ops per tensor (282 tensors on nano:
    # 15 -> 5 ms per step on this CPU); the same AdamW update
    optimizer = torch.optim.AdamW(parameter_groups(model, cfg.train.lr, cfg.train.backbone_lr_mult, cfg.train.weight_decay), lr=cfg.train.lr, fused=True)
    queue = TemporalQueue(train_store, cfg.train.queue_length, model)  # VAD's history frames (inert for a non-temporal model)

    step = 0
    if resume:
        load_model_state(model, state["model"], str(last_path))
        optimizer.load_state_dict(state["optimizer"])
        step = int(state["step"])
        selection.restore(state, last_path)
        torch.set_rng_state(state["rng"])
        if info.is_main and not asked_resume:
            print(f"{out_dir} holds this run, interrupted at step {step}: resuming it", file=sys.stderr)
    _install_fault_hook(optimizer, info.rank, step)
    if info.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        remove_stale_temps(out_dir)
        save_yaml(cfg, out_dir / "config.yaml")
        if resume:
            _truncate_log(out_dir / "log.jsonl", step)

    ddp_model = DistributedDataParallel(model, find_unused_parameters=True) if info.world_size > 1 else model
    tb = None
    if info.is_main:
        try:
            from torch.utils.tensorboard import SummaryWriter  # heavy: torch

            tb = SummaryWriter(str(out_dir / "tensorboard"))
        except ImportError:
            tb = None

    saved = {"step": step if resume else None}

    def checkpoint(name: str) -> None:
        if info.is_main:
            if not all(torch.isfinite(p).all() for p in model.parameters()):
                raise NonFiniteLossError(f"the weights hold NaN or inf at step {step}; {name} was not written (lower train.lr)")
            save_checkpoint(out_dir / name, {
                "model": model.state_dict(), "optimizer": optimizer.state_dict(), "step": step,
                "epoch": step // steps_per_epoch, "config": to_dict(cfg), "rng": torch.get_rng_state(),
                "dictionary": dictionary_record,
                "selected_on": cfg.train.select_on if name == SELECTED_NAME else None, "selection": selection.record(),
                "pairs": pair_record,
            })
        if name == "last.pt":
            saved["step"] = step  # what a PeerLostError tells the user --resume continues from

    bar = tqdm(total=total_steps, initial=step, desc="train", disable=not (progress and info.is_main), dynamic_ncols=True)
    log_file = open(out_dir / "log.jsonl", "a") if info.is_main else None
    model.train()
    started, samples_seen = time.perf_counter(), 0
    try:
        while step < total_steps:
            epoch, offset = divmod(step, steps_per_epoch)
            sampler.set_epoch(epoch)
            indices = list(sampler)
            for batch_index in range(offset, steps_per_epoch):
                if step >= total_steps:
                    break
                chunk = indices[batch_index * cfg.train.batch_size:(batch_index + 1) * cfg.train.batch_size]
                batch = collate([train_store[i] for i in chunk]).to(info.device)
                factor = lr_factor(step, total_steps, cfg.train.warmup_steps, cfg.train.warmup_ratio, cfg.train.min_lr_ratio)
                for group in optimizer.param_groups:
                    group["lr"] = cfg.train.lr * group.get("lr_mult", 1.0) * factor
                inputs, targets, dropped = batch.inputs, batch.targets, None
                if cfg.train.keyframe_weight > 0:  # from the true ego status, before any dropout
                    targets = dataclasses.replace(targets, plan_weight=keyframe_weights(
                        inputs.ego_status, targets.ego_future, targets.ego_future_mask, cfg.train.keyframe_weight,
                        cfg.train.keyframe_scale, cfg.train.keyframe_cap))
                if cfg.train.ego_dropout > 0:
                    dropped = ego_dropout_mask(len(batch), cfg.train.ego_dropout, cfg.train.seed, step).to(info.device)
                    inputs = drop_ego_status(inputs, dropped)
                inputs, prev_bev = queue.prepare(model, chunk, inputs, info.device, dropped)  # no_grad, eval mode
                with autocast(info.device, cfg.train.amp):  # train.amp=bf16: bfloat16 autocast (engine/precision.py)
                    outputs = ddp_model(inputs, prev_bev=prev_bev)
                    _check_finite_outputs(outputs, step)
                    terms = loss_fn(outputs, targets)
                _check_finite(terms, step)
                optimizer.zero_grad(set_to_none=True)
                terms["total"].backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.train.grad_clip, foreach=True)
                if not torch.isfinite(grad_norm):
                    raise NonFiniteLossError(f"the gradient norm is {float(grad_norm)} at step {step}; training stopped before "
                                             "the weights changed (lower train.lr, or check the batch for bad values)")
                optimizer.step()
                step += 1
                samples_seen += len(batch) * info.world_size
                if info.is_main and (step % cfg.train.log_every_steps == 0 or step == total_steps):
                    speed = samples_seen / max(1e-9, time.perf_counter() - started)
                    record = {"step": step, "epoch": epoch, "lr": optimizer.param_groups[0]["lr"],
                              "grad_norm": float(grad_norm), "samples_per_s": speed,
                              **{f"loss/{k}": float(v.detach()) for k, v in terms.items()}}
                    log_file.write(dumps(record, indent=None) + "\n")
                    log_file.flush()
                    if tb is not None:
                        for k, v in record.items():
                            if k != "step":
                                tb.add_scalar(k, v, step)
                    bar.set_postfix(loss=f"{record['loss/total']:.3f}", sps=f"{speed:.1f}")
                bar.update(1)
                # at an epoch's end last.pt is written after the val / holdout pass (below), so a
                # resumed run never skips that pass nor the selection it makes
                if step % cfg.train.checkpoint_every_steps == 0 and step % steps_per_epoch and step < total_steps:
                    checkpoint("last.pt")
            end_of_epoch = step % steps_per_epoch == 0 or step >= total_steps
            epoch_done = (step - 1) // steps_per_epoch + 1
            if end_of_epoch and (val_store is not None or holdout is not None) and info.is_main:
                if epoch_done % cfg.train.val_every_epochs == 0 or step >= total_steps:
                    # val: logged for the curves only; it never chooses a checkpoint
                    scores = evaluate_loss(model, val_store, cfg, info.device) if val_store is not None else {}
                    if holdout is not None:
                        scores.update(score_holdout(model, holdout, cfg, info.device))
                    log_file.write(dumps({"step": step, "epoch": epoch_done, **scores}, indent=None) + "\n")
                    log_file.flush()
                    if tb is not None:
                        for k, v in scores.items():
                            tb.add_scalar(k, v, step)
                    if holdout is not None and selection.offer(scores["holdout/plan_l2"], step):
                        checkpoint(SELECTED_NAME)
            if step % steps_per_epoch == 0 and cfg.train.keep_epochs:  # whole epochs only
                checkpoint(epoch_checkpoint_name(epoch_done))
            checkpoint("last.pt")
    except RuntimeError as e:
        if info.world_size == 1 or isinstance(e, NonFiniteLossError):
            raise
        first_line = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        where = f"{last_path} (step {saved['step']})" if saved["step"] is not None else "the start (no checkpoint yet)"
        raise PeerLostError(f"rank {info.rank} of {info.world_size} stopped at step {step}: {first_line}. If another rank "
                            f"died or hung, its own error above says why; then rerun the same command with --resume "
                            f"to continue from {where}") from e
    finally:
        bar.close()
        if log_file is not None:
            log_file.close()
        if tb is not None:
            tb.close()

    summary = {"steps": step, "steps_per_epoch": steps_per_epoch, "world_size": info.world_size,
               "final_checkpoint": "last.pt", "selection": selection.record(), "pairs": pair_record,
               "seconds": time.perf_counter() - started, "samples_per_s": samples_seen / max(1e-9, time.perf_counter() - started),
               **world_record(data_dir)}
    checksum = _param_checksum(model)
    if info.world_size > 1:
        gathered = [None] * info.world_size
        dist.all_gather_object(gathered, checksum)
        summary["replica_checksums"] = gathered
        dist.barrier()
    else:
        summary["replica_checksums"] = [checksum]
    if info.is_main:
        write_json(out_dir / "summary.json", summary, indent=1)
    return summary


def _truncate_log(path: Path, step: int) -> None:
    """Drop log lines written after the checkpoint we resume from, so the log reads as one run."""
    if not path.exists():
        return
    kept = [line for line in path.read_text().splitlines() if line.strip() and json.loads(line).get("step", 0) <= step]
    atomic_write_text(path, "".join(line + "\n" for line in kept))
