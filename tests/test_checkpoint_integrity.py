"""Every checkpoint read is checked (issue 26): a shipped file against SHA256SUMS whoever reads it, every written
checkpoint against the SHA-256 of its weights, and a bad, foreign or incomplete file is a ``ValueError`` that names
it (exit status 2 on the command line), never torch's text or a ``KeyError``."""

from __future__ import annotations

import pickle
import shutil
import warnings
import zipfile
from pathlib import Path

import pytest
import torch as th

import armait.checkpoint_io as checkpoint_io
from armait.checkpoint_io import UncheckedCheckpointWarning, read_checkpoint
from armait.checkpoints import load_planner, shipped_path
from armait.cli import main
from armait.mec_planner import MecLearnedPlanner
from armait.planner import MAX_DISTANCE_BIAS, LearnedPlanner, check_distance_bias, make_policy
from armait.recipes import CPU_POLICY

TINY_POLICY = {**CPU_POLICY, "d_model": 32, "n_heads": 4, "n_layers": 1}
ENV_KWARGS = {"n_devices": 8, "n_uavs": 2}


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    planner = LearnedPlanner(make_policy(ENV_KWARGS, TINY_POLICY), ENV_KWARGS, metadata={"policy_kwargs": TINY_POLICY})
    return planner.save(tmp_path / "tiny.pt")


def flip_weight_byte(source: Path, target: Path) -> None:
    """Copy ``source`` with one bit flipped inside its largest tensor: torch still loads it (the probe's case)."""
    with zipfile.ZipFile(source) as archive:
        record = max(archive.infolist(), key=lambda info: info.file_size)
    data = bytearray(source.read_bytes())
    data[record.header_offset + 30 + len(record.filename) + len(record.extra) + 100] ^= 0x01
    target.write_bytes(bytes(data))


@pytest.fixture
def shipped_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A shipped folder holding dc50.pt with one flipped weight bit and the real SHA256SUMS."""
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    flip_weight_byte(shipped_path("dc50"), folder / "dc50.pt")
    shutil.copyfile(checkpoint_io.SHIPPED_FOLDER / "SHA256SUMS", folder / "SHA256SUMS")
    monkeypatch.setattr(checkpoint_io, "SHIPPED_FOLDER", folder)
    return folder


def test_set_prior_and_every_reader_refuse_an_altered_shipped_checkpoint(tmp_path, shipped_folder, capsys):
    out = tmp_path / "out.pt"
    assert main(["set-prior", str(shipped_folder / "dc50.pt"), "--distance-bias", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("armait set-prior: error: shipped checkpoint") and "is altered" in err[0]
    assert not out.exists()
    (tmp_path / "link.pt").symlink_to(shipped_folder / "dc50.pt")  # a link is checked as the file it names
    for path in (shipped_folder / "dc50.pt", tmp_path / "link.pt"):
        with pytest.raises(ValueError, match="is altered: SHA-256"):
            read_checkpoint(path)


def test_set_prior_refuses_an_out_in_the_shipped_folder(tiny, shipped_folder, capsys):
    target = shipped_folder / "dc50.pt"  # the test's folder: a regression must not write over a real shipped file
    before = target.read_bytes()
    assert main(["set-prior", str(tiny), "--distance-bias", "1", "--out", str(target)]) == 2
    assert "is in the shipped checkpoint folder, which only the package writes" in capsys.readouterr().err
    assert target.read_bytes() == before


def test_a_written_checkpoint_records_its_weights_sha256_and_a_changed_weight_is_refused(tiny, tmp_path):
    payload = th.load(tiny, weights_only=True)
    assert len(payload["weights_sha256"]) == 64
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checkpoint with its digest loads without a warning
        LearnedPlanner.load(tiny)
    key = next(iter(payload["state_dict"]))
    payload["state_dict"][key] = payload["state_dict"][key] + 1e-3
    th.save(payload, tmp_path / "changed.pt")
    with pytest.raises(ValueError, match="changed.pt' is altered: its weights differ from their recorded SHA-256"):
        LearnedPlanner.load(tmp_path / "changed.pt")


def test_an_unrecorded_checkpoint_outside_the_folder_warns_unless_it_is_an_exact_shipped_copy(tmp_path, capsys):
    shutil.copyfile(shipped_path("dc50"), tmp_path / "copy.pt")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_checkpoint(tmp_path / "copy.pt")
    flip_weight_byte(shipped_path("dc50"), tmp_path / "tampered.pt")
    with pytest.warns(UncheckedCheckpointWarning, match="records no SHA-256 of its weights"):
        read_checkpoint(tmp_path / "tampered.pt")
    out = tmp_path / "prior.pt"
    assert main(["set-prior", str(tmp_path / "tampered.pt"), "--distance-bias", "1", "--out", str(out)]) == 0
    assert "armait set-prior: warning: checkpoint" in capsys.readouterr().err
    assert "weights_sha256" in th.load(out, weights_only=True)  # the copy records one


def write_foreign_files(folder: Path) -> dict[str, str]:
    (folder / "empty.pt").write_bytes(b"")
    (folder / "garbage.pt").write_bytes(b"\x00not a checkpoint" * 8)
    (folder / "pickle.pt").write_bytes(pickle.dumps({"format": "armait-planner-1", "code": print}, protocol=4))
    foreign = "is not a planner checkpoint"
    return {"empty": "is an empty file, not a planner checkpoint", "garbage": foreign, "pickle": foreign}


def test_bad_checkpoint_files_say_so_without_torch_text(tmp_path, capsys):
    instances = tmp_path / "in.json"
    instances.write_text('[{"depot_xy": [500, 500], "devices_xy": [[510, 500]], "data_mb": [1]}]')
    for name, fragment in write_foreign_files(tmp_path).items():
        path = tmp_path / f"{name}.pt"
        with pytest.raises(ValueError, match=fragment) as caught:
            load_planner(path)
        assert "weights_only" not in str(caught.value)
        argv = ["solve", "--instances", str(instances), "--planners", "learned", "--checkpoint", str(path)]
        assert main([*argv, "--json", str(tmp_path / "o.json")]) == 2
        err = capsys.readouterr().err
        assert err.startswith("armait solve: error: checkpoint") and fragment in err and "weights_only" not in err
        assert len(err.strip().splitlines()) == 1


def test_a_wrong_scenario_or_incomplete_checkpoint_is_a_value_error(tiny, tmp_path, capsys):
    payload = th.load(tiny, weights_only=True)
    incomplete = {key: value for key, value in payload.items() if key != "env_kwargs"}
    th.save(incomplete, tmp_path / "no_env.pt")
    partial = {**payload, "state_dict": dict(list(payload["state_dict"].items())[:-2])}
    partial.pop("weights_sha256", None)
    th.save(partial, tmp_path / "partial.pt")
    cases = {
        shipped_path("mec100"): "is a 'mec-moves' \\(Case 1\\) checkpoint, not a Case 2 planner's",
        tmp_path / "no_env.pt": "is incomplete: it has no env_kwargs",
        tmp_path / "partial.pt": "partial.pt' lacks weights",
    }
    instances = tmp_path / "in.json"
    instances.write_text('[{"depot_xy": [500, 500], "devices_xy": [[510, 500]], "data_mb": [1]}]')
    for path, fragment in cases.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UncheckedCheckpointWarning)  # partial.pt records no digest
            with pytest.raises(ValueError, match=fragment):
                load_planner(path)
        argv = ["solve", "--instances", str(instances), "--planners", "learned", "--checkpoint", str(path)]
        assert main([*argv, "--json", str(tmp_path / "o.json")]) == 2
        err = capsys.readouterr().err
        assert "armait solve: error:" in err and "unexpected" not in err
    mec = th.load(shipped_path("mec100"), weights_only=True)
    th.save({key: value for key, value in mec.items() if key != "move_kwargs"}, tmp_path / "mec.pt")
    with pytest.warns(UncheckedCheckpointWarning), pytest.raises(ValueError, match="it has no move_kwargs"):
        MecLearnedPlanner.load(tmp_path / "mec.pt")


def test_the_distance_prior_is_bounded(tiny, tmp_path, capsys):
    assert check_distance_bias(MAX_DISTANCE_BIAS) == MAX_DISTANCE_BIAS
    with pytest.raises(ValueError, match="distance_bias must be at most 1000"):
        load_planner(tiny, distance_bias=1e308)
    instances = tmp_path / "in.json"
    instances.write_text('[{"depot_xy": [500, 500], "devices_xy": [[510, 500]], "data_mb": [1]}]')
    argv = ["solve", "--instances", str(instances), "--planners", "learned", "--checkpoint", str(tiny)]
    assert main([*argv, "--distance-bias", "1e308", "--json", str(tmp_path / "o.json")]) == 2
    assert "armait solve: error: --distance-bias must be at most 1000" in capsys.readouterr().err
    assert main(["set-prior", str(tiny), "--distance-bias", "1e308", "--out", str(tmp_path / "p.pt")]) == 2
    assert not (tmp_path / "o.json").exists() and not (tmp_path / "p.pt").exists()


@pytest.mark.parametrize("bad", [0, -5, 2.5, True])
def test_load_planner_refuses_a_size_that_is_not_a_positive_integer(tiny, bad):
    with pytest.raises(ValueError, match="n_devices must be None or a positive integer"):
        load_planner(tiny, n_devices=bad)
