"""wandb: a resumed run continues the same wandb run, runs carry job_type and tags, and the
offline reader checks every record's checksum."""

import struct

import pytest

from sgm.training.train import train
from sgm.wandb_offline import BLOCK, HEADER, find_runs, read_run
from helpers import compose_cfg


def test_resumed_training_continues_the_same_wandb_run(tiny_synth, tmp_path):
    common = ["ablation=m", "logger=wandb", "trainer.limit_train_batches=1", "trainer.limit_val_batches=0",
              "sample_sheet=false", "quick_eval.windows=0", "checkpoint_every=null", "logger.tags=[probe]"]
    first = train(compose_cfg(tiny_synth, tmp_path, *common, "trainer.max_epochs=1"))
    assert first["batches_seen"] == 1
    again = train(compose_cfg(tiny_synth, tmp_path, *common, "trainer.max_epochs=2", "ckpt_path=last"))
    assert again["batches_seen"] == 2
    runs = [read_run(p) for p in find_runs(tmp_path / "run")]
    assert len(runs) == 2  # one offline file per process, both of the one run
    assert runs[0].id and runs[0].id == runs[1].id
    for r in runs:
        assert r.job_type == "train"
        assert set(r.tags) == {"m", tiny_synth.name, "probe"}
    # a fresh run (no checkpoint to resume) is a new wandb run
    fresh = train(compose_cfg(tiny_synth, tmp_path / "other", *common, "trainer.max_epochs=1"))
    assert fresh["batches_seen"] == 1
    (other,) = [read_run(p) for p in find_runs(tmp_path / "other" / "run")]
    assert other.id != runs[0].id


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    """An offline run with one record longer than a block (FIRST / MIDDLE / LAST pieces)."""
    import wandb

    tmp = tmp_path_factory.mktemp("wb")
    run = wandb.init(project="sgm-test", dir=str(tmp), mode="offline", job_type="probe", tags=["a", "b"])
    run.log({"long": "x" * (3 * BLOCK)})
    for i in range(50):
        run.log({"loss": float(i)})
    run.finish()
    (path,) = find_runs(tmp)
    return path


def _records(data: bytes):
    """(offset, type, length) of every record after the file header."""
    pos, out = 7, []
    while pos + HEADER <= len(data):
        left = BLOCK - pos % BLOCK
        if left < HEADER:
            pos += left
            continue
        _, length, kind = struct.unpack("<IHB", data[pos:pos + HEADER])
        if kind == 0 and length == 0:
            pos += left
            continue
        out.append((pos, kind, length))
        pos += HEADER + length
    return out


def test_reader_reassembles_records_split_over_blocks(run_file):
    r = read_run(run_file)
    assert [row["long"] for row in r.history if "long" in row] == ["x" * (3 * BLOCK)]
    assert r.series("loss")[-1][1] == 49.0 and r.job_type == "probe" and r.tags == ["a", "b"]
    kinds = {k for _, k, _ in _records(run_file.read_bytes())}
    assert {1, 2, 3, 4} <= kinds


@pytest.mark.parametrize("which", ["full", "middle"])
def test_reader_rejects_a_record_with_a_flipped_byte(run_file, tmp_path, which):
    data = bytearray(run_file.read_bytes())
    pos, _, length = next(r for r in _records(bytes(data)) if r[1] == (1 if which == "full" else 3) and r[2] > 8)
    data[pos + HEADER + length // 2] ^= 0x01
    bad = tmp_path / "run-bad.wandb"
    bad.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=f"record at byte {pos} fails its CRC check"):
        read_run(bad)


def test_reader_rejects_a_truncated_file(run_file, tmp_path):
    data = run_file.read_bytes()
    pos, _, length = _records(data)[-1]
    cut = tmp_path / "run-cut.wandb"
    cut.write_bytes(data[:pos + HEADER + length - 3])
    with pytest.raises(ValueError, match="truncated|CRC"):
        read_run(cut)
