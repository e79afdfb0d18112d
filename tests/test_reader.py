"""The one reader of inputs (cosim.reader): what it refuses, what it records, and that provenance,
resume, a sweep's reuse and a cluster's shipping all follow what it recorded — a system's ``.ssv``
included, which round 2 of the trust work found missing from all four."""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import pytest

from cosim import reader
from cosim.errors import RecipeError
from hostile import TreeGuard, assert_refused, assert_trials_intact, cli
from test_reader_audit import P2P, RUN, SYSTEM, _bare_ssd_with_ssv


def test_read_records_the_resolved_path_role_and_digest_in_every_ledger_recording(tmp_path):
    import hashlib

    (tmp_path / "a.txt").write_bytes(b"alpha")
    os.symlink(tmp_path / "a.txt", tmp_path / "link.txt")
    with reader.recording() as outer:
        assert reader.read(tmp_path / "a.txt", "test file") == b"alpha"
        with reader.recording() as inner:
            assert reader.hash_file(tmp_path / "link.txt", "test file") == hashlib.sha256(b"alpha").hexdigest()
    assert reader.read(tmp_path / "a.txt", "test file") == b"alpha"      # recorded nowhere: no ledger open
    entry = outer.entries[str(tmp_path / "a.txt")]
    assert (entry.role, entry.sha256, entry.size) == ("test file", hashlib.sha256(b"alpha").hexdigest(), 5)
    assert list(inner.entries) == [str(tmp_path / "a.txt")] and list(outer.entries) == [str(tmp_path / "a.txt")]
    assert outer.names(tmp_path) == {"test file a.txt": entry}


@pytest.mark.parametrize("make, what", [
    (lambda p: p.mkdir(), r"is a folder, expected a CSV reference"),
    (lambda p: os.mkfifo(p), r"is a named pipe \(FIFO\), expected a regular CSV reference"),
    (lambda p: None, "no such CSV reference"),
    (lambda p: os.symlink(p.parent / "gone", p), "no such CSV reference"),
])
def test_what_is_not_a_regular_file_is_called_what_it_is_and_a_pipe_is_never_opened(make, what, tmp_path):
    path = tmp_path / "input.csv"
    make(path)
    with reader.recording() as ledger, pytest.raises(RecipeError, match=rf"^here: \S+input\.csv: {what}$"):
        reader.read(path, "CSV reference", where="here")
    assert not ledger.entries


def test_a_file_over_the_limit_is_refused_unread(tmp_path):
    (tmp_path / "big").write_bytes(b"x" * 2049)
    with pytest.raises(RecipeError, match=r"^here: \S+big: the measured file is 2049 bytes: expected at most 2048 "
                                          r"bytes$"):
        reader.read(tmp_path / "big", "measured file", where="here", limit=2048)


def test_archive_members_are_named_by_the_archive(tmp_path):
    (tmp_path / "x.ssp").write_bytes(b"zip")
    (tmp_path / "unpacked").mkdir()
    (tmp_path / "unpacked" / "a.ssv").write_bytes(b"<x/>")
    with reader.recording() as ledger:
        reader.hash_file(tmp_path / "x.ssp", "system archive")
        reader.extracted(tmp_path / "unpacked", tmp_path / "x.ssp")
        reader.read(tmp_path / "unpacked" / "a.ssv", "parameter set")
    assert sorted(ledger.names(tmp_path)) == ["parameter set x.ssp!/a.ssv", "system archive x.ssp"]


def _ssv_case(tmp_path: Path) -> tuple[Path, Path]:
    ssd = _bare_ssd_with_ssv(tmp_path)
    recipe = tmp_path / "r.toml"
    recipe.write_text(RUN.format(plant=SYSTEM + f'system = "{ssd.relative_to(tmp_path).as_posix()}"', reference=P2P)
                      .replace("trials = 3", "trials = 6"))
    return recipe, ssd.parent / "resources" / "a.ssv"


def _change_a_parameter(ssv: Path) -> None:
    text = ssv.read_text()
    assert 'value="0.5"' in text, text
    ssv.write_text(text.replace('value="0.5"', 'value="0.7"', 1))


def test_a_changed_ssv_is_not_resumed_over(tmp_path):
    recipe, ssv = _ssv_case(tmp_path)
    # exit 5: the series' error grows over the 3 trials (kappa = 1 on its DC gain of 3), said, not hidden
    assert cli(["run", recipe, "--output", tmp_path / "cut", "--trials", "3", "-q", "--no-rerun"]).code == 5
    manifest = json.loads((tmp_path / "cut" / "cosim-manifest.json").read_text())
    assert "parameter set bare/resources/a.ssv" in manifest["provenance"]["inputs"]
    _change_a_parameter(ssv)
    with TreeGuard(tmp_path, allowed=[]) as guard:
        outcome = cli(["run", "--resume", tmp_path / "cut", "-q"])
    assert_refused(outcome, 2, r"the SHA-256 of the parameter set bare/resources/a\.ssv changed: \w+… -> \w+… since "
                               "these results were computed; start it afresh")
    guard.assert_untouched()
    assert_trials_intact(tmp_path / "cut", 3)


def test_a_sweep_does_not_reuse_runs_made_with_another_ssv(tmp_path):
    recipe, ssv = _ssv_case(tmp_path)
    args = ["sweep", recipe, "--runs", "1", "--trials", "2", "--output", tmp_path / "sweep", "-q"]
    assert cli(args).code == 0
    _change_a_parameter(ssv)
    assert_refused(cli(args), 2, r"the SHA-256 of the parameter set bare/resources/a\.ssv changed")


def test_a_bare_ssd_packs_its_ssv_for_a_cluster(tmp_path):
    """What a worker elsewhere receives holds the parameter set the .ssd names: run from the archive,
    the system has the .ssv's parameters (not the FMU's defaults)."""
    from cosim.fmu.ssp import pack_ssd, read_system_file

    recipe, ssv = _ssv_case(tmp_path)
    ssd = ssv.parent.parent / "SystemStructure.ssd"
    data = pack_ssd(ssd, "[plant] system")
    with zipfile.ZipFile(__import__("io").BytesIO(data)) as z:
        assert z.read("resources/a.ssv") == ssv.read_bytes()
        assert sorted(z.namelist()) == ["SystemStructure.ssd", "resources/a.fmu", "resources/a.ssv", "resources/b.fmu"]
    (tmp_path / "packed.ssp").write_bytes(data)
    packed = read_system_file(str(tmp_path / "packed.ssp"), tmp_path, "[plant] system")
    bare = read_system_file(str(ssd), tmp_path, "[plant] system")
    assert [c.parameters for c in packed.components] == [c.parameters for c in bare.components]
    assert packed.components[0].parameters["num[0]"] == 0.5


def test_a_bare_ssd_named_by_a_relative_path_packs_its_fmus(tmp_path, monkeypatch):
    from cosim.fmu.ssp import pack_ssd

    _ssv_case(tmp_path)
    monkeypatch.chdir(tmp_path)
    with zipfile.ZipFile(__import__("io").BytesIO(pack_ssd(Path("bare/SystemStructure.ssd"), "[plant] system"))) as z:
        assert sorted(z.namelist()) == ["SystemStructure.ssd", "resources/a.fmu", "resources/a.ssv", "resources/b.fmu"]


def test_a_cluster_sweep_refuses_an_input_it_cannot_ship(tmp_path):
    """An input read through a recipe key that is a list element cannot be pointed at a worker's copy:
    refused before anything runs rather than computed on a worker without it."""
    from cosim.recipe import load_recipe
    from cosim.sweep import _check_points, _shipment, sweep_points

    recipe_path, ssv = _ssv_case(tmp_path)
    recipe = load_recipe(recipe_path)
    points = sweep_points(recipe)
    ledgers = _check_points(recipe, points, None, None)
    shipped = _shipment([recipe], ledgers)[0]
    assert list(shipped) == ["plant.system"] and shipped["plant.system"].suffix == ".ssp"
    stray = tmp_path / "stray.csv"
    stray.write_text("1\n")
    with reader.recording(ledgers[0]):
        reader.read(stray, "CSV reference")
    with pytest.raises(RecipeError, match=r"cannot send the CSV reference \S+stray\.csv to the cluster: the point "
                                          r"reads it, but no recipe key names it"):
        _shipment([recipe], ledgers)
