"""The hostile corpus, round 2, provenance: an input file changed between a run and what continues it.

For each kind of input a recipe can draw on — a system's ``.ssd``, ``.ssv`` and ``.ssm`` files and the
FMUs beside it, an ``.ssp`` archive, a vendor FMU (alone or as a system component), a CSV reference —
the file is changed after the first command, and each command that continues a folder is tried:
``cosim run --resume``, ``cosim sweep`` into the same folder (reuse), and ``cosim step`` of a
manual-iterations run.  Each must refuse with exit 2 and one line naming that file
(``the SHA-256 of the <role> <name> changed``), touch nothing outside the folder, and leave the
completed trials intact.  The same commands with the file unchanged go ahead (the control case).
"""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.fmu import build as fmu_build
from hostile import TreeGuard, assert_ok, assert_refused, assert_trials_intact, cli
from test_reader_audit import P2P, RUN, SYSTEM, _bare_ssd_with_ssv, _series_spec


def _renamed_ssd(tmp_path: Path) -> Path:
    """A bare .ssd whose component a reads a vendor-named .ssv through a .ssm mapping."""
    from test_system_ssv import renamed_file, variant

    with zipfile.ZipFile(variant(tmp_path, "renamed", renamed_file)) as z:
        z.extractall(tmp_path / "bare")
    return tmp_path / "bare" / "SystemStructure.ssd"


def _flip_number(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, (path, text[:400])
    path.write_text(text.replace(old, new, 1))


def _append_byte(path: Path) -> None:
    with open(path, "ab") as f:      # the zip's central directory stays readable; its bytes differ
        f.write(b"\0")


def _rewrite_member(archive: Path, member: str, old: bytes, new: bytes) -> None:
    with zipfile.ZipFile(archive) as z:
        members = {n: z.read(n) for n in z.namelist()}
    assert old in members[member]
    members[member] = members[member].replace(old, new, 1)
    with zipfile.ZipFile(archive, "w") as z:
        for n, data in members.items():
            z.writestr(n, data)


def _vendor_copy(tmp_path: Path, name: str = "vendor.fmu") -> Path:
    shutil.copyfile(fmu_build.build_fmu("lti", 2).path, tmp_path / name)
    return tmp_path / name


def case(kind: str, tmp_path: Path) -> tuple[str, callable, str]:
    """(recipe text, the change, the regex naming the changed input) for one kind of input."""
    if kind == "ssv":
        ssd = _bare_ssd_with_ssv(tmp_path)
        return (RUN.format(plant=SYSTEM + 'system = "bare/SystemStructure.ssd"', reference=P2P),
                lambda: _flip_number(ssd.parent / "resources" / "a.ssv", 'value="0.5"', 'value="0.7"'),
                r"parameter set bare/resources/a\.ssv")
    if kind == "ssm":
        ssd = _renamed_ssd(tmp_path)
        return (RUN.format(plant=SYSTEM + 'system = "bare/SystemStructure.ssd"', reference=P2P),
                lambda: _flip_number(ssd.parent / "resources" / "vendor.ssm", 'target="num[1]"', 'target="num[2]"'),
                r"parameter mapping bare/resources/vendor\.ssm")
    if kind == "ssd":
        ssd = _bare_ssd_with_ssv(tmp_path)
        return (RUN.format(plant=SYSTEM + 'system = "bare/SystemStructure.ssd"', reference=P2P),
                lambda: _flip_number(ssd, 'source="resources/a.ssv"', 'source="resources/a.ssv" '),
                r"system structure file bare/SystemStructure\.ssd")
    if kind == "component FMU beside an .ssd":
        ssd = _bare_ssd_with_ssv(tmp_path)
        return (RUN.format(plant=SYSTEM + 'system = "bare/SystemStructure.ssd"', reference=P2P),
                lambda: _append_byte(ssd.parent / "resources" / "b.fmu"), r"FMU bare/resources/b\.fmu")
    if kind == "ssp member":
        from cosim.fmu.ssp import write_ssp

        archive = write_ssp(tmp_path / "series.ssp", _series_spec())
        return (RUN.format(plant=SYSTEM + 'system = "series.ssp"', reference=P2P),
                lambda: _rewrite_member(archive, "SystemStructure.ssd", b'value="0.5"', b'value="0.6"'),
                r"system archive series\.ssp")
    if kind == "vendor FMU":
        fmu = _vendor_copy(tmp_path)
        return (RUN.format(plant='fmu = "vendor.fmu"\nisolate = "never"\nstep = 0.1', reference=P2P),
                lambda: _append_byte(fmu), r"FMU vendor\.fmu")
    if kind == "vendor component of an inline system":
        fmu = _vendor_copy(tmp_path, "b.fmu")
        return (RUN.format(plant='ilc_input = ["a.u"]\nilc_enters = "input"\nstep = 0.1\nisolate = "never"\n'
                                 '[plant.system]\nconnections = ["a.y -> b.u"]\noutputs = ["b.y"]\n'
                                 '[plant.system.components.a]\nfmu = "lti"\n'
                                 '[plant.system.components.b]\nfmu = "b.fmu"', reference=P2P),
                lambda: _append_byte(fmu), r"FMU b\.fmu")
    if kind == "CSV reference":
        np.savetxt(tmp_path / "ref.csv", np.sin(np.linspace(0, 3, 40)), delimiter=",")
        return (RUN.format(plant='fmu = "lti"\nstep = 0.1', reference='kind = "csv"\nfile = "ref.csv"\nsamples = 40'),
                lambda: np.savetxt(tmp_path / "ref.csv", np.cos(np.linspace(0, 3, 40)), delimiter=","),
                r"CSV reference ref\.csv")
    raise AssertionError(kind)


KINDS = ["ssv", "ssm", "ssd", "component FMU beside an .ssd", "ssp member", "vendor FMU",
         "vendor component of an inline system", "CSV reference"]


def _measured(tmp_path: Path, k: int) -> Path:
    """A measured trial of the recipe's plant: its output is b.y for the systems here, else y."""
    name = "b.y" if "system" in (tmp_path / "r.toml").read_text() else "y"
    path = tmp_path / f"measured_{k}.csv"
    path.write_text(f"{name}\n" + "\n".join(repr(0.02 * (k + 1) * float(np.sin(0.1 * n))) for n in range(40)) + "\n")
    return path


def assert_ran(outcome) -> None:
    """Every trial ran: exit 0, or 5 when the fixture's design does not learn in its trials (kappa = 1 on
    a series of DC gain 3 grows its error; the run says so) — its learning is not what is tested here."""
    assert outcome.code in (0, 5), f"exit {outcome.code}: {outcome.err}"
    assert "Traceback" not in outcome.err and "internal error" not in outcome.err, outcome.err


def _begin(command: str, recipe: Path, tmp_path: Path) -> Path:
    """The folder a first command leaves (3 trials done, or a manual run with 1 trial recorded)."""
    if command == "run --resume":
        out = tmp_path / "run"
        assert_ran(cli(["run", recipe, "--output", out, "--trials", "3", "--no-rerun", "-q"]))
    elif command == "sweep reuse":
        out = tmp_path / "sweep"
        assert_ok(cli(["sweep", recipe, "--runs", "1", "--trials", "3", "--output", out, "-q"]))
    else:
        out = tmp_path / "machine"
        assert_ok(cli(["step", "--init", recipe, "--output", out, "--trials", "5", "--no-rerun"]))
        assert_ok(cli(["step", out, "--measured", _measured(tmp_path, 0)]))
    return out


def _continue(command: str, recipe: Path, out: Path, tmp_path: Path):
    if command == "run --resume":
        return cli(["run", "--resume", out, "--trials", "5", "-q"])
    if command == "sweep reuse":
        return cli(["sweep", recipe, "--runs", "2", "--trials", "3", "--output", out, "-q"])
    return cli(["step", out, "--measured", _measured(tmp_path, 1)])


COMMANDS = ["run --resume", "sweep reuse", "step"]


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("kind", KINDS)
def test_a_changed_input_is_refused_by_every_command_that_continues_a_folder(kind, command, tmp_path):
    text, change, named = case(kind, tmp_path)
    recipe = tmp_path / "r.toml"
    recipe.write_text(text)
    out = _begin(command, recipe, tmp_path)
    kept = assert_trials_intact(out) if command != "sweep reuse" else None
    change()
    _measured(tmp_path, 1)      # the next measurement, made before the guard looks
    with TreeGuard(tmp_path, allowed=[]) as guard:
        outcome = _continue(command, recipe, out, tmp_path)
    assert_refused(outcome, 2, rf"the SHA-256 of the {named} changed: \w+… -> \w+…")
    guard.assert_untouched()
    if kept is not None:
        assert_trials_intact(out, kept)


@pytest.mark.parametrize("command", COMMANDS)
def test_with_every_input_unchanged_each_command_goes_on(command, tmp_path):
    """The control: the same folders continue when nothing changed (a refusal above is the change's)."""
    text, _, _ = case("ssv", tmp_path)
    recipe = tmp_path / "r.toml"
    recipe.write_text(text)
    out = _begin(command, recipe, tmp_path)
    assert_ran(_continue(command, recipe, out, tmp_path))
    if command == "run --resume":
        assert_trials_intact(out, 5)
    elif command == "step":
        assert_trials_intact(out, 2)
