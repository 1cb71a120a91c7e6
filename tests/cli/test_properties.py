"""Property tests: the override parser, the CLI's perturbation parsers, the predictions
validator, the store reader and the nuScenes converter give a correct result or a clear error
(``ConfigError`` / ``ValueError`` / ``StoreError`` / ``NuScenesDataError``), never a traceback
of another kind."""

import atexit
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from causalvad.config import ConfigError, apply_overrides, load_yaml
from causalvad.engine.run_config import run_preset
from causalvad.engine.inference import load_predictions
from causalvad.eval.evaluate import align, parse_context_noise, parse_perturb

BASE = run_preset("smoke")
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ---- the override parser: numbers as Python and YAML 1.2 read them ---------------------------

@pytest.mark.parametrize("raw, value", [
    ("1e-4", 1e-4), ("2E-3", 2e-3), ("1.5e+2", 150.0), ("3", 3.0), ("-0.5", -0.5), (".5", 0.5), ("1_0.5", 10.5), ("inf", math.inf),
])
def test_float_keys_read_numbers_as_python_does(raw, value):
    assert apply_overrides(BASE, [f"train.lr={raw}"]).train.lr == value


@pytest.mark.parametrize("raw, value", [("010", 10), ("0o10", 8), ("0x1F", 31), ("1e1", 10), ("1_000", 1000), ("+7", 7)])
def test_int_keys_read_yaml_1_2_integers(raw, value):
    assert apply_overrides(BASE, [f"train.seed={raw}"]).train.seed == value


@pytest.mark.parametrize("raw", ["yes", "on", "1", "maybe"])
def test_only_true_and_false_are_booleans(raw):
    with pytest.raises(ConfigError, match="model.frozen_bn.*true or false"):
        apply_overrides(BASE, [f"model.frozen_bn={raw}"])


def test_yaml_1_2_scalars():
    assert load_yaml("[1e-4, 010, 0o17, yes, .inf, ~, true]") == [1e-4, 10, 15, "yes", math.inf, None, True]
    assert math.isnan(load_yaml(".nan"))


@FAST
@given(st.floats(allow_nan=False, allow_infinity=False))
def test_any_float_round_trips(x):
    for text in (repr(x), f"{x:e}", f"{x:E}"):
        assert apply_overrides(BASE, [f"train.lr={text}"]).train.lr == float(text)


@FAST
@given(st.integers(min_value=-10**12, max_value=10**12))
def test_any_integer_round_trips(n):
    assert apply_overrides(BASE, [f"train.seed={n}"]).train.seed == n
    k = abs(n) + 1
    assert apply_overrides(BASE, [f"scis.k=[{k},{k},{k}]"]).scis.k == (k, k, k)
    assert apply_overrides(BASE, [f"scis.k={k},{k},{k}"]).scis.k == (k, k, k)


KEYS = st.sampled_from(["train.lr", "train.seed", "train.device", "scis.k", "model.frozen_bn", "model", "train", "train.lr.x",
                        "nope", "", ".", "train.", "model.loss"]) | st.text(max_size=12)


@FAST
@given(KEYS, st.text(max_size=30))
def test_any_override_is_a_result_or_a_config_error(key, value):
    try:
        cfg = apply_overrides(BASE, [f"{key}={value}"])
    except ConfigError:
        return
    # accepted: the field kept its type
    parts = key.strip().split(".")
    before, after = BASE, cfg
    for part in parts:
        before, after = getattr(before, part), getattr(after, part)
    assert type(after) is type(before)


# ---- the perturbation parsers the CLI uses --------------------------------------------------

def test_perturb_and_noise_hand_cases():
    assert parse_perturb("ego_velocity=0.5") == {"factor": 0.5}
    assert parse_perturb("ego_velocity=100mps") == {"fixed_mps": 100.0}
    assert parse_perturb(None) is None
    assert parse_context_noise("agent=0.7") == {"target": "agent", "magnitude": 0.7}
    assert parse_context_noise("map=0") == {"target": "map", "magnitude": 0.0}
    for bad in ("ego_velocity=abc", "ego_velocity=nan", "ego_velocity=infmps", "speed=1", "ego_velocity="):
        with pytest.raises(ValueError, match="--perturb"):
            parse_perturb(bad)
    for bad in ("agent=-0.1", "agent=nan", "ego=0.5", "map="):
        with pytest.raises(ValueError, match="--context-noise"):
            parse_context_noise(bad)


@FAST
@given(st.text(max_size=25))
def test_perturb_parsers_never_raise_anything_else(spec):
    for parse, needle in ((parse_perturb, "--perturb"), (parse_context_noise, "--context-noise")):
        try:
            out = parse(spec)
        except ValueError as e:
            assert needle in str(e)
            continue
        assert out is None or all(math.isfinite(v) for v in out.values() if isinstance(v, float))


# ---- the predictions validator --------------------------------------------------------------

class _Store:
    split = "val"

    def __init__(self, tokens):
        self.tokens = tokens

    def __len__(self):
        return len(self.tokens)

    def __getitem__(self, i):
        return type("S", (), {"token": self.tokens[i]})()


STORE_TOKENS = [f"t{i}" for i in range(6)]


@FAST
@given(st.lists(st.sampled_from(STORE_TOKENS + ["alien"]), max_size=9), st.booleans())
def test_align_refuses_unknown_repeated_and_partial_tokens(tokens, allow_partial):
    preds = {"token": np.array(tokens, dtype=np.str_), "plan": np.zeros((len(tokens), 6, 2))}
    try:
        samples, order, _ = align(preds, _Store(STORE_TOKENS), allow_partial=allow_partial, source="P")
    except ValueError as e:
        message = str(e)
        if "alien" in tokens:
            assert "not in split 'val'" in message
        elif len(set(tokens)) < len(tokens):
            assert "repeats" in message
        else:
            assert not allow_partial and f"covers {len(tokens)} of the 6 frames" in message and "--allow-partial" in message
        return
    assert "alien" not in tokens and len(set(tokens)) == len(tokens)
    assert allow_partial or len(tokens) == 6
    assert [s.token for s in samples] == tokens and [STORE_TOKENS[i] for i in order] == tokens


SHAPES = st.lists(st.integers(0, 7), min_size=0, max_size=4).map(tuple)


@FAST
@given(st.integers(0, 5), SHAPES, st.sampled_from([0.0, np.nan, np.inf]), st.booleans())
def test_load_predictions_is_a_result_or_a_named_error(n_tokens, plan_shape, fill, with_plan):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "p.npz"
        arrays = {"token": np.array([f"t{i}" for i in range(n_tokens)], dtype=np.str_)}
        if with_plan:
            arrays["plan"] = np.full(plan_shape, fill)
        np.savez(path, **arrays)
        try:
            preds = load_predictions(path)
        except ValueError as e:
            assert str(path) in str(e)
            return
    valid_shape = plan_shape == (n_tokens, 6, 2)
    assert with_plan and valid_shape and (fill == 0.0 or n_tokens == 0)
    assert preds["plan"].shape == (n_tokens, 6, 2)


# ---- the store reader on corrupted bytes: a StoreError naming the file, or the exact samples --

def _store_bytes():
    """A two-shard split written once: {file name: bytes} of its shards and manifest, the samples."""
    import dataclasses

    from sample_factory import make_sample

    from causalvad.data.store import StoreWriter

    with tempfile.TemporaryDirectory() as tmp:
        # a constant raster keeps the shards small (a few kB), so flips often land in zip headers
        samples = [dataclasses.replace(make_sample(i, n_boxes=2, n_map=1, scene=f"s{i // 2}"),
                                       raster=np.full((3, 100, 100), 0.25, np.float32)) for i in range(4)]
        writer = StoreWriter(tmp, "train", {"test": True}, num_shards=2)
        writer.write_shard(0, samples[:2])
        writer.write_shard(1, samples[2:])
        writer.finish()
        files = {p.name: p.read_bytes() for p in sorted((Path(tmp) / "train").iterdir())}
    return files, samples


STORE_FILES, STORE_SAMPLES = _store_bytes()
SHARD = "shard-00000.npz"


def _same_samples(a, b) -> bool:
    import dataclasses

    for x, y in zip(a, b, strict=True):
        for f in dataclasses.fields(x):
            u, v = getattr(x, f.name), getattr(y, f.name)
            if isinstance(u, np.ndarray) or isinstance(v, np.ndarray):
                if u is None or v is None or u.dtype != v.dtype or not np.array_equal(u, v, equal_nan=True):
                    return False
            elif u != v:
                return False
    return True


def _read_all(files: dict, verify: bool):
    from causalvad.data.store import Store

    with tempfile.TemporaryDirectory() as tmp:
        split = Path(tmp) / "train"
        split.mkdir()
        for name, data in files.items():
            (split / name).write_bytes(data)
        return list(Store(tmp, "train", verify=verify)), split.name


def _flips(size: int):
    # flips anywhere, and more of them in the zip headers at both ends of the file
    position = st.one_of(st.integers(0, 120), st.integers(max(0, size - 400), size - 1), st.integers(0, size - 1))
    return st.lists(st.tuples(position, st.integers(1, 255)), min_size=1, max_size=4)


@FAST
@given(_flips(len(STORE_FILES[SHARD])), st.booleans())
@example(flips=[(2653, 1)], verify=False)  # a .npy header byte: numpy's header parser raised tokenize.TokenError
def test_flipped_shard_bytes_give_a_store_error_or_the_exact_samples(flips, verify):
    from causalvad.data.store import StoreError

    data = bytearray(STORE_FILES[SHARD])
    for position, mask in flips:
        data[position] ^= mask
    changed = bytes(data) != STORE_FILES[SHARD]
    try:
        samples, _ = _read_all({**STORE_FILES, SHARD: bytes(data)}, verify)
    except StoreError as e:
        assert changed and SHARD in str(e)
        return
    assert not (verify and changed), "verify=True let an altered shard through"
    assert _same_samples(samples, STORE_SAMPLES)


@FAST
@given(st.integers(0, len(STORE_FILES[SHARD]) - 1), st.binary(max_size=64))
def test_truncated_or_extended_shards_are_named(keep, tail):
    from causalvad.data.store import StoreError

    data = STORE_FILES[SHARD][:keep] + tail
    assume(len(data) != len(STORE_FILES[SHARD]))  # same length is a flip (the test above)
    with pytest.raises(StoreError, match=rf"{SHARD} is truncated or altered: {len(data)} bytes"):
        _read_all({**STORE_FILES, SHARD: data}, verify=False)


@FAST
@given(_flips(len(STORE_FILES["manifest.json"])))
def test_flipped_manifest_bytes_give_a_store_error_or_the_exact_samples(flips):
    from causalvad.data.store import StoreError

    data = bytearray(STORE_FILES["manifest.json"])
    for position, mask in flips:
        data[position] ^= mask
    try:
        samples, _ = _read_all({**STORE_FILES, "manifest.json": bytes(data)}, verify=True)
    except StoreError as e:
        assert "manifest.json" in str(e) or "shard" in str(e), str(e)
        return
    assert _same_samples(samples, STORE_SAMPLES)


# ---- the nuScenes converter on malformed JSON tables: a NuScenesDataError naming the table file
# (and the field), or the same samples as the intact export -----------------------------------

NUSC_VERSION = "v1.0-mini"
# bytes JSON never allows unescaped, inside a string or outside one: inserting any of them breaks the file
_BAD_BYTES = [b for b in range(32) if b not in (9, 10, 13)]


def _nuscenes_export():
    """A one-scene, four-frame export (made once) and its conversion (the reference samples)."""
    if not hasattr(_nuscenes_export, "cached"):
        from nuscenes_world import make_world

        from causalvad.data.nuscenes_convert import convert_nuscenes
        from causalvad.data.nuscenes_export import export_samples
        from causalvad.data.store import open_store

        root = Path(tempfile.mkdtemp(prefix="nusc-props-"))
        atexit.register(shutil.rmtree, root, True)
        export_samples(make_world(scenes=1, frames=4), root / "nusc", version=NUSC_VERSION, split="train", progress=False)
        convert_nuscenes(root / "nusc", NUSC_VERSION, root / "store", split="export", progress=False)
        _nuscenes_export.cached = root / "nusc", list(open_store(root / "store", "export"))
    return _nuscenes_export.cached


def _corrupt_and_convert(table: str, change):
    """Copy the export, rewrite ``<table>.json`` with ``change(bytes) -> bytes``, convert it."""
    from causalvad.data.nuscenes_convert import convert_nuscenes
    from causalvad.data.store import open_store

    source, _ = _nuscenes_export()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "nusc"
        shutil.copytree(source, root)
        path = root / NUSC_VERSION / f"{table}.json"
        path.write_bytes(change(path.read_bytes()))
        convert_nuscenes(root, NUSC_VERSION, Path(tmp) / "store", split="export", progress=False)
        return list(open_store(Path(tmp) / "store", "export"))


def _table_names():
    from causalvad.data.nuscenes_tables import TABLE_FIELDS

    return sorted(TABLE_FIELDS)


def _retyped(value):
    return 7 if isinstance(value, str) else "x"  # a number for a string, a string for anything else


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(_table_names()), st.sampled_from(["drop", "retype"]), st.integers(0, 10 ** 6), st.integers(0, 10 ** 6))
def test_a_record_missing_a_field_or_of_the_wrong_type_is_named(table, how, record_pick, field_pick):
    import json

    from causalvad.data.nuscenes_tables import TABLE_FIELDS
    from causalvad.data.nuscenes_layout import NuScenesDataError

    source, reference = _nuscenes_export()
    records = json.loads((source / NUSC_VERSION / f"{table}.json").read_text())
    assume(records)
    i = record_pick % len(records)
    field = sorted(records[i])[field_pick % len(records[i])]

    def change(data: bytes) -> bytes:
        rows = json.loads(data)
        if how == "drop":
            del rows[i][field]
        else:
            rows[i][field] = _retyped(rows[i][field])
        return json.dumps(rows).encode()

    try:
        samples = _corrupt_and_convert(table, change)
    except NuScenesDataError as e:
        message = str(e)
        assert f"{table}.json" in message, message
        assert f"record {i} " in message and repr(field) in message, message
        return
    # only a field neither the devkit nor the converter reads may change without an error
    assert field not in TABLE_FIELDS[table], (table, how, field)
    assert _same_samples(samples, reference)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(_table_names()), st.sampled_from(["truncate", "junk", "not a list", "not records"]),
       st.floats(0.0, 1.0), st.lists(st.integers(0, 255), max_size=6), st.sampled_from(_BAD_BYTES))
def test_a_truncated_or_junked_table_is_named(table, how, where, junk, bad):
    from causalvad.data.nuscenes_layout import NuScenesDataError

    def change(data: bytes) -> bytes:
        at = int(where * (len(data.rstrip()) - 1))  # strictly inside the JSON text
        if how == "truncate":
            return data[:at]
        if how == "junk":  # at least one byte no JSON text may hold there, and any others
            return data[:at] + bytes(junk[:3]) + bytes([bad]) + bytes(junk[3:]) + data[at:]
        if how == "not a list":
            return b'{"records": ' + data + b"}"
        return b"[" + data + b"]"  # a list of one list, not of records

    with pytest.raises(NuScenesDataError) as info:
        _corrupt_and_convert(table, change)
    message = str(info.value)
    assert f"{table}.json" in message, message
    if how in ("truncate", "junk"):
        assert "not valid JSON" in message or "not UTF-8" in message, message
    elif how == "not a list":
        assert "expected a JSON list of records, got dict" in message, message
    else:
        assert "record 0 is list; expected a JSON object" in message, message


@pytest.mark.parametrize("raw", ["#", "~", "null", " #x"])
def test_null_is_refused_for_a_field_that_needs_a_value(raw):
    # found by hypothesis: YAML reads these as null, and train.lr=None trained nothing sensible
    with pytest.raises(ConfigError, match=r"'train\.lr' expects a value like 0\.0002, got null"):
        apply_overrides(run_preset("smoke"), [f"train.lr={raw}"])
