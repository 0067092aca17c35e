"""Never lose a user's data, never crash: every careless-user case as a test.

Each refusal is exit 2 with exactly one line on stderr and no traceback, and the user's files
survive byte for byte; each output is created new (no temporary left, the user's umask), and
``--force`` replaces only the command's own earlier output.  In-process calls of the CLI's main.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from mr_strut_model import outputs
from mr_strut_model.cli import main
from mr_strut_model.io_csv import read_columns, write_columns

ROOT = Path(__file__).resolve().parents[1]
REF_BAG = ROOT / "bags" / "quasi_steady_v0.1_i1"
MEASURED = ("time_s", "displacement_m", "current_a", "velocity_m_s", "p_fluid_pa", "p_gas_pa", "force_n")


def snapshot(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root`` (hidden ones too) with its bytes (None for a directory)."""
    out: dict[str, bytes | None] = {}
    for p in sorted(root.rglob("*")):
        out[str(p.relative_to(root))] = None if p.is_dir() and not p.is_symlink() else (
            p.read_bytes() if p.is_file() else b"->" + os.readlink(p).encode())
    return out


def refused(capsys, argv: list[str], needle: str = "") -> str:
    """Run the CLI, assert exit 2 with one stderr line (containing ``needle``); return it."""
    capsys.readouterr()
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, (argv, rc, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err and "error:" in lines[0]
    assert needle in lines[0], (needle, lines[0])
    return lines[0]


def ok(capsys, argv: list[str]) -> str:
    capsys.readouterr()
    rc = main(argv)
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    return cap.out


@pytest.fixture(scope="module")
def measured_csv(tmp_path_factory) -> Path:
    """A measured run as CSV: the reference bag's stroke, its pressures from the model."""
    d = tmp_path_factory.mktemp("measured")
    full = d / "full.csv"
    assert main(["simulate", str(REF_BAG), "--out", str(full)]) == 0
    cols = read_columns(full, MEASURED)
    path = d / "measured.csv"
    write_columns(path, {c: v[:2500] for c, v in cols.items()})  # 0.25 s: the commands run in a second
    return path


@pytest.fixture
def work(tmp_path, measured_csv, monkeypatch) -> Path:
    """A fresh directory with a copy of the measured CSV and of the reference bag; cwd there."""
    shutil.copy(measured_csv, tmp_path / "run.csv")
    shutil.copytree(REF_BAG, tmp_path / "bag")
    monkeypatch.chdir(tmp_path)
    return tmp_path


# -- "Data destroyed" ---------------------------------------------------------------------------
def test_report_into_a_directory_holding_files_leaves_them(work, capsys):
    d = work / "results"
    (d / "sub").mkdir(parents=True)
    (d / "notes.txt").write_text("my notes\n")
    (d / "sub" / "fig.png").write_bytes(b"\x89PNG mine")
    before = snapshot(work)
    refused(capsys, ["report", "bag", "--out", "results", "--no-fit", "--quiet"], "refusing to overwrite")
    refused(capsys, ["report", "bag", "--out", "results", "--no-fit", "--quiet", "--force"], "not replaced")
    assert snapshot(work) == before


def test_report_over_its_own_project_directory_leaves_it(work, capsys):
    proj = work / "proj"
    proj.mkdir()
    shutil.move(work / "bag", proj / "bag")
    (proj / "notes.md").write_text("beside the bags\n")
    before = snapshot(work)
    for extra in ([], ["--force"]):
        refused(capsys, ["report", "proj", "--out", "proj", "--no-fit", "--quiet", *extra], "is an input of this run")
        refused(capsys, ["report", "proj/bag", "--out", "proj", "--no-fit", "--quiet", *extra], "holds the input")
    refused(capsys, ["report", "proj", "--out", "proj/bag", "--no-fit", "--quiet", "--force"], "input")
    assert snapshot(work) == before


def test_report_over_a_file_leaves_it_and_nothing_hidden(work, capsys):
    (work / "summary.txt").write_text("keep me\n")
    before = snapshot(work)
    for extra in ([], ["--force"]):
        refused(capsys, ["report", "bag", "--out", "summary.txt", "--no-fit", "--quiet", *extra], "not a directory")
    assert snapshot(work) == before  # no .summary.txt.old<pid>


def test_validate_json_over_its_input_leaves_it(work, capsys):
    before = snapshot(work)
    for extra in ([], ["--force"]):
        refused(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", "run.csv", *extra], "input")
        refused(capsys, ["validate", "bag", "--no-fit", "--quiet", "--json", "bag/metadata.yaml", *extra], "input bag")
        refused(capsys, ["validate", "bag", "--no-fit", "--quiet", "--json", "bag/new.json", *extra], "input bag")
        refused(capsys, ["diagnose", "run.csv", "--quiet", "--json", "run.csv", *extra], "input")
    assert snapshot(work) == before


def test_validate_json_through_a_link_to_its_input_is_refused(work, capsys):
    os.link(work / "run.csv", work / "hard.json")
    (work / "soft.json").symlink_to("run.csv")
    before = snapshot(work)
    for name in ("hard.json", "soft.json"):
        refused(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", name, "--force"], "input")
    assert snapshot(work) == before


def test_simulate_over_its_input_leaves_it(work, capsys):
    before = snapshot(work)
    for extra in ([], ["--force"]):
        refused(capsys, ["simulate", "run.csv", "--out", "run.csv", *extra], "is an input of this run")
        refused(capsys, ["simulate", "bag", "--out", "bag", *extra], "input")
        refused(capsys, ["simulate", "bag", "--out", "bag/pred.csv", *extra], "inside the input bag")
    assert snapshot(work) == before


def test_simulate_over_an_existing_csv_is_refused_and_force_replaces_only_its_own(work, capsys):
    (work / "existing.csv").write_text("time_s,mine\n0,1\n")
    before = snapshot(work)
    refused(capsys, ["simulate", "run.csv", "--out", "existing.csv"], "exists; refusing to overwrite")
    refused(capsys, ["simulate", "run.csv", "--out", "existing.csv", "--force"], "not replaced, even with --force")
    assert snapshot(work) == before
    ok(capsys, ["simulate", "run.csv", "--out", "pred.csv"])
    first = (work / "pred.csv").read_bytes()
    refused(capsys, ["simulate", "run.csv", "--out", "pred.csv", "--params", "initial"], "exists")
    assert (work / "pred.csv").read_bytes() == first
    ok(capsys, ["simulate", "run.csv", "--out", "pred.csv", "--params", "initial", "--force"])
    assert (work / "pred.csv").read_bytes() != first  # its own earlier output, replaced
    assert sorted(p.name for p in work.iterdir()) == [".pred.csv.mr-strut-output.json", "bag", "existing.csv",
                                                     "pred.csv", "run.csv"]


def test_simulated_bag_force_replaces_only_a_simulated_bag(work, capsys):
    ok(capsys, ["simulate", "run.csv", "--out", "nb"])
    # the bag and its manifest (hidden; rosbag2 readers go by metadata.yaml's file list)
    assert sorted(p.name for p in (work / "nb").iterdir()) == [".mr-strut-output.json", "metadata.yaml", "nb.mcap"]
    ok(capsys, ["simulate", "run.csv", "--out", "nb", "--params", "initial", "--force"])
    (work / "nb" / "notes.txt").write_text("mine\n")
    before = snapshot(work)
    refused(capsys, ["simulate", "run.csv", "--out", "nb", "--force"], "notes.txt")
    shutil.copytree(REF_BAG, work / "recorded")
    refused(capsys, ["simulate", "run.csv", "--out", "recorded", "--force"], "not written by mr-strut simulate")
    assert snapshot(work) == {**before, **snapshot_under(work, "recorded")}


def snapshot_under(root: Path, name: str) -> dict[str, bytes | None]:
    return {k: v for k, v in snapshot(root).items() if k == name or k.startswith(name + "/")}


def test_report_force_replaces_its_own_earlier_report_only(work, capsys):
    old = os.umask(0o027)
    try:
        ok(capsys, ["report", "run.csv", "--out", "rep", "--no-fit", "--quiet"])
    finally:
        os.umask(old)
    assert (work / "rep").stat().st_mode & 0o777 == 0o750
    for f in (work / "rep").rglob("*"):
        assert f.stat().st_mode & 0o777 == (0o750 if f.is_dir() else 0o640), f
    marker = json.loads((work / "rep" / ".mr-strut-output.json").read_text())
    assert marker["written_by"] == "report"
    assert marker["files"]["index.html"] == hashlib.sha256((work / "rep" / "index.html").read_bytes()).hexdigest()
    refused(capsys, ["report", "run.csv", "--out", "rep", "--no-fit", "--quiet"], "refusing to overwrite")
    first = (work / "rep" / "index.html").read_bytes()
    ok(capsys, ["report", "run.csv", "--out", "rep", "--no-fit", "--quiet", "--force"])  # unchanged: replaced
    assert (work / "rep" / "index.html").read_bytes() == first
    (work / "rep" / "my_notes.txt").write_text("mine\n")
    before = snapshot(work)
    refused(capsys, ["report", "run.csv", "--out", "rep", "--no-fit", "--quiet", "--force"], "my_notes.txt")
    assert snapshot(work) == before
    (work / "rep" / "my_notes.txt").unlink()
    # a user's edit of index.html: the report is no longer only the command's
    (work / "rep" / "index.html").write_bytes(first.replace(b"</body>", b"<p>my comment</p></body>"))
    before = snapshot(work)
    refused(capsys, ["report", "run.csv", "--out", "rep", "--no-fit", "--quiet", "--force"],
            "holds index.html, changed since report wrote it")
    assert snapshot(work) == before
    (work / "rep" / "index.html").unlink()
    (work / "rep" / "index.html").symlink_to(work / "run.csv")  # a link put in its place
    refused(capsys, ["report", "run.csv", "--out", "rep", "--no-fit", "--quiet", "--force"], "now a symlink")
    (work / "rep" / "index.html").unlink()
    assert sorted(p.name for p in work.iterdir()) == ["bag", "rep", "run.csv"]  # no temporary left


def test_validate_json_force_replaces_its_own_json_only(work, capsys):
    ok(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", "v.json"])
    assert "tests" in json.loads((work / "v.json").read_text())
    refused(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", "v.json"], "exists")
    ok(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", "v.json", "--force"])
    (work / "other.json").write_text('{"mine": 1}\n')
    refused(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", "other.json", "--force"],
            "not validate's output")
    assert (work / "other.json").read_text() == '{"mine": 1}\n'


def test_force_takes_no_file_that_only_looks_like_the_commands_own(work, capsys):
    """A measured run with simulate's header, a user's JSON with validate's keys and one more, and
    the command's own file edited since: each is left in place, with --force (one line, exit 2)."""
    shutil.copy(work / "run.csv", work / "my_measured_run.csv")  # the very header simulate writes
    assert (work / "my_measured_run.csv").read_text().splitlines()[0] == ",".join(MEASURED)
    ok(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", "v.json"])
    notes = json.loads((work / "v.json").read_text())
    notes["my_comment"] = "the seal was replaced before this run"
    (work / "notes.json").write_text(json.dumps(notes))
    before = snapshot(work)
    refused(capsys, ["simulate", "run.csv", "--out", "my_measured_run.csv", "--force"],
            "my_measured_run.csv: exists and is not simulate's output")
    refused(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", "notes.json", "--force"],
            "notes.json: exists and is not validate's output")
    refused(capsys, ["diagnose", "run.csv", "--quiet", "--json", "v.json", "--force"],
            "v.json: exists and is not diagnose's output")  # validate's, not diagnose's
    assert snapshot(work) == before
    # the command's own output, edited by the user since: kept
    ok(capsys, ["simulate", "run.csv", "--out", "pred.csv"])
    with (work / "pred.csv").open("a") as fh:
        fh.write("# checked against the rig log\n")
    (work / "v.json").write_text((work / "v.json").read_text().replace('"tests"', '"tests" ', 1))
    before = snapshot(work)
    refused(capsys, ["simulate", "run.csv", "--out", "pred.csv", "--force"],
            "pred.csv: changed since simulate wrote it")
    refused(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", "v.json", "--force"],
            "v.json: changed since validate wrote it")
    assert snapshot(work) == before
    # the manifest is beside the file, hidden; the file itself is the documented CSV / JSON
    side = json.loads((work / ".pred.csv.mr-strut-output.json").read_text())
    assert side["written_by"] == "simulate" and side["file"] == "pred.csv" and len(side["sha256"]) == 64
    assert (work / "pred.csv").read_text().splitlines()[0] == ",".join(MEASURED)


def test_simulate_bag_force_only_over_its_own_unchanged_bag(work, capsys):
    ok(capsys, ["simulate", "run.csv", "--out", "nb"])
    ok(capsys, ["simulate", "run.csv", "--out", "nb", "--force", "--params", "initial"])
    meta = work / "nb" / "metadata.yaml"
    meta.write_text(meta.read_text() + "# re-recorded on rig B\n")
    before = snapshot(work)
    refused(capsys, ["simulate", "run.csv", "--out", "nb", "--force"], "holds metadata.yaml, changed since simulate")
    assert snapshot(work) == before


def test_campaign_force_after_a_user_appended_a_line_leaves_it(work, capsys, monkeypatch):
    from mr_strut_model import excitation

    monkeypatch.setattr(excitation, "paper_campaign", lambda: [excitation.constant_velocity(0.1, 1.0, stroke_m=0.01)])
    ok(capsys, ["campaign", "--out", "camp"])
    ok(capsys, ["campaign", "--out", "camp", "--force"])  # its own, unchanged: replaced
    f = next((work / "camp").glob("*.csv"))
    with f.open("a") as fh:
        fh.write("9.9,0.001,0.1,0.5\n")
    before = snapshot(work)
    refused(capsys, ["campaign", "--out", "camp", "--force"], f"holds {f.name}, changed since")
    assert snapshot(work) == before
    # a directory of an older version's marker (no checksums) is not taken either
    marker = work / "camp" / ".mr-strut-output.json"
    marker.write_text(json.dumps({"written_by": "mr-strut campaign", "files": [f.name]}))
    refused(capsys, ["campaign", "--out", "camp", "--force"], "has no checksums")


# -- "Tracebacks instead of a one-line error" ----------------------------------------------------
def test_simulate_on_a_directory_named_csv_and_a_symlink_loop(work, capsys):
    (work / "x.csv").mkdir()
    (work / "loop1").symlink_to("loop2")
    (work / "loop2").symlink_to("loop1")
    refused(capsys, ["simulate", "x.csv", "--out", "o.csv"], "x.csv: is a directory, not a CSV file")
    refused(capsys, ["simulate", "loop1", "--out", "o.csv"], "loop1: Too many levels of symbolic links")
    refused(capsys, ["validate", "loop1", "--quiet"], "loop1: Too many levels of symbolic links")
    refused(capsys, ["inspect", "loop1"], "loop1: Too many levels of symbolic links")
    refused(capsys, ["simulate", "run.csv", "--out", "loop1"], "loop1")
    assert not (work / "o.csv").exists()


def test_output_below_a_regular_file(work, capsys):
    (work / "f").write_text("a file\n")
    refused(capsys, ["simulate", "run.csv", "--out", "f/x.csv"], "f/x.csv: f is a file, not a directory")
    refused(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", "f/v.json"], "f is a file, not a dir")
    assert (work / "f").read_text() == "a file\n"


def test_validate_json_into_a_directory(work, capsys):
    (work / "D").mkdir()
    refused(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", "D"], "D: is a directory")
    assert list((work / "D").iterdir()) == []


def test_campaign_out_over_a_file(work, capsys):
    (work / "FILE").write_text("mine\n")
    refused(capsys, ["campaign", "--out", "FILE"], "not a directory")
    refused(capsys, ["campaign", "--out", "FILE/sub"], "not a directory")
    assert (work / "FILE").read_text() == "mine\n"


def test_report_out_dot_leaves_no_temporary(work, capsys):
    before = snapshot(work)
    for extra in ([], ["--force"]):
        refused(capsys, ["report", "run.csv", "--out", ".", "--no-fit", "--quiet", *extra], "holds the input")
        refused(capsys, ["report", str(work / "run.csv"), "--out", ".", "--no-fit", "--quiet", *extra],
                "holds the input")
    (work / "empty").mkdir()
    os.chdir(work / "empty")
    for extra in ([], ["--force"]):
        refused(capsys, ["report", "../run.csv", "--out", ".", "--no-fit", "--quiet", *extra], "current directory")
    assert snapshot(work) == {**before, "empty": None}
    assert not [p for p in work.parent.iterdir() if ".tmp" in p.name]  # nothing like ..tmp<pid> beside it


def test_a_huge_pressure_is_refused_before_any_output(work, capsys):
    cols = read_columns(work / "run.csv", MEASURED)
    cols["p_fluid_pa"][50] = 1e300
    write_columns(work / "huge.csv", cols)
    refused(capsys, ["validate", "huge.csv", "--quiet", "--json", "v.json"], "p_fluid_pa reaches 1e+300")
    assert not (work / "v.json").exists()


def test_a_failure_after_the_json_is_written_leaves_no_json(work, capsys, monkeypatch):
    """The JSON is renamed into place only once the command has succeeded."""
    from mr_strut_model.workbench import validate

    monkeypatch.setattr(validate, "format_report", lambda out: 1 / 0)
    capsys.readouterr()
    assert main(["validate", "run.csv", "--no-fit", "--quiet", "--json", "new/dir/v.json"]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "internal error: ZeroDivisionError" in err and "Traceback" not in err
    assert sorted(p.name for p in work.iterdir()) == ["bag", "run.csv"]  # not even the directories it made


def test_a_closed_stdout_ends_quietly_keeping_the_whole_json(work, capsys, monkeypatch):
    """`mr-strut validate ... --json v.json | head`: the reader went away during the printout."""
    from mr_strut_model.workbench import validate

    def closed(out):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(validate, "format_report", closed)
    monkeypatch.setattr(os, "dup2", lambda *a: None)  # leave pytest's stdout alone
    capsys.readouterr()
    assert main(["validate", "run.csv", "--no-fit", "--quiet", "--json", "v.json"]) == 141
    assert capsys.readouterr().err == "" and "tests" in json.loads((work / "v.json").read_text())


def test_demo_replaces_only_its_own_working_directory(work, capsys, monkeypatch):
    """The default out/demo is the demo's own: replaced when it holds only an earlier demo's
    output; another --out needs --force, on the same terms; anything else is refused."""
    from mr_strut_model.workbench import demo

    ran: list[str] = []
    monkeypatch.setattr(demo, "main", lambda a: ran.append(a.out) or 0)
    (work / "mine").mkdir()
    (work / "mine" / "notes.txt").write_text("mine\n")
    refused(capsys, ["demo", "--out", "mine"], "refusing to overwrite")
    refused(capsys, ["demo", "--out", "mine", "--force"], "mine: exists and is not demo's output")
    earlier = work / "out" / "demo"
    (earlier / "campaign").mkdir(parents=True)
    (earlier / "campaign" / "quasi_steady.csv").write_text("time_s\n0\n")
    (earlier / "diagnose.json").write_text("{}\n")
    refused(capsys, ["demo"], "not demo's output")  # what the demo writes, but no manifest of it
    outputs.write_marker(earlier, "demo")  # as the demo leaves it
    ok(capsys, ["demo"])
    refused(capsys, ["demo", "--out", "out/demo"], "refusing to overwrite")
    ok(capsys, ["demo", "--out", "out/demo", "--force"])
    (earlier / "notes.txt").write_text("mine\n")
    refused(capsys, ["demo"], "notes.txt, which demo did not write")
    (earlier / "notes.txt").unlink()
    # a user's own recording put among the demo's campaign: never deleted
    (earlier / "campaign" / "my_rig_run.csv").write_text("time_s,p_fluid_pa\n0,1\n")
    before = snapshot(work)
    refused(capsys, ["demo"], "holds campaign/my_rig_run.csv, which demo did not write")
    refused(capsys, ["demo", "--out", "out/demo", "--force"], "my_rig_run.csv")
    assert snapshot(work) == before
    assert ran == ["out/demo", "out/demo"] and (work / "mine" / "notes.txt").exists()

    def interrupted(a):  # Ctrl-C while the demo works in NAME.tmp
        Path(a.out).with_name(Path(a.out).name + ".tmp").mkdir(parents=True)
        raise KeyboardInterrupt

    monkeypatch.setattr(demo, "main", interrupted)
    capsys.readouterr()
    assert main(["demo", "--out", "new/demo"]) == 130
    assert "interrupted (SIGINT)" in capsys.readouterr().err and not (work / "new").exists()


# -- "Taken silently, or said wrongly" -----------------------------------------------------------
def test_the_same_run_twice_is_refused_naming_both(work, capsys):
    shutil.copy(work / "run.csv", work / "copy.csv")
    refused(capsys, ["validate", "run.csv", "run.csv", "--no-fit", "--quiet"], "run.csv: is given twice")
    line = refused(capsys, ["validate", "run.csv", "copy.csv", "--no-fit", "--quiet"], "holds the same run as")
    assert "copy.csv" in line and "run.csv" in line
    shutil.copytree(work / "bag", work / "bag2")
    line = refused(capsys, ["diagnose", "bag", "bag2", "--quiet"], "holds the same run as")
    assert "bag2" in line


def _rescaled(work: Path, name: str, column: str, factor: float) -> Path:
    cols = read_columns(work / "run.csv", MEASURED)
    cols[column] = cols[column] * factor
    write_columns(work / name, cols)
    return work / name


def test_time_in_ms_and_current_in_ma_are_refused_by_every_command(work, capsys):
    ms = _rescaled(work, "ms.csv", "time_s", 1e3)
    ma = _rescaled(work, "ma.csv", "current_a", 1e3)
    for cmd in (["simulate", "{}", "--out", "o.csv"], ["validate", "{}", "--no-fit", "--quiet"],
                ["report", "{}", "--out", "r", "--no-fit", "--quiet"], ["diagnose", "{}", "--quiet"]):
        refused(capsys, [a.replace("{}", str(ms)) for a in cmd], "looks like ms")
        refused(capsys, [a.replace("{}", str(ma)) for a in cmd], "looks like mA")
    capsys.readouterr()
    assert main(["inspect", str(ms)]) == 0 and "looks like ms" in capsys.readouterr().out
    assert not (work / "o.csv").exists() and not (work / "r").exists()


def test_a_bag_in_ms_or_ma_is_refused_by_simulate_too(work, capsys):
    from mr_strut_model.prediction_bag import write_prediction_bag

    cols = read_columns(work / "run.csv", MEASURED)
    for name, column, factor, needle in (("ms_bag", "time_s", 1e3, "looks like ms"),
                                         ("ma_bag", "current_a", 1e3, "looks like mA")):
        write_prediction_bag(work / name, {**cols, column: cols[column] * factor}, 1.7e9, {"generator": "a test"})
        refused(capsys, ["simulate", name, "--out", "o.csv"], needle)
        refused(capsys, ["validate", name, "--no-fit", "--quiet"], needle)
    assert not (work / "o.csv").exists()


def test_a_duplicated_column_and_an_over_long_row_are_refused(work, capsys):
    text = (work / "run.csv").read_text().splitlines()
    (work / "dup.csv").write_text("\n".join([text[0] + ",p_fluid_pa"] + [r + ",1.0" for r in text[1:]]) + "\n")
    rows = list(text)
    rows[7] = rows[7] + ",0.5"
    (work / "long.csv").write_text("\n".join(rows) + "\n")
    rows[7] = text[7] + ","  # a trailing delimiter adds an empty cell: that is fine
    (work / "trailing.csv").write_text("\n".join(rows) + "\n")
    for cmd in ("simulate", "validate"):
        tail = ["--out", "o.csv"] if cmd == "simulate" else ["--no-fit", "--quiet"]
        refused(capsys, [cmd, "dup.csv", *tail], "column p_fluid_pa appears twice in the header (columns 5 and 8)")
        refused(capsys, [cmd, "long.csv", *tail], "row 7 has 8 fields, header has 7")
    ok(capsys, ["validate", "trailing.csv", "--no-fit", "--quiet"])


def test_yaml_numbers_read_as_written(work, capsys):
    from mr_strut_model.params import load_parameter_set

    text = (ROOT / "src" / "mr_strut_model" / "mr_strut_model" / "config" / "identified.yaml").read_text()
    assert "beta_pa" in text
    lines = [("  beta_pa: 3e8" if ln.strip().startswith("beta_pa:") else ln) for ln in text.splitlines()]
    (work / "p.yaml").write_text("\n".join(lines) + "\n")
    assert load_parameter_set(work / "p.yaml")["beta_pa"] == 3e8
    lines = [("  beta_pa: 1e308" if ln.strip().startswith("beta_pa:") else ln) for ln in text.splitlines()]
    (work / "p2.yaml").write_text("\n".join(lines) + "\n")
    line = refused(capsys, ["simulate", "run.csv", "--out", "o.csv", "--params", "p2.yaml"], "out of bounds")
    assert "not a number" not in line
    ok(capsys, ["simulate", "run.csv", "--out", "o.csv", "--params", "p.yaml"])


def test_bag_directory_without_metadata_and_a_foreign_mcap(work, capsys):
    nometa = work / "nometa"
    nometa.mkdir()
    shutil.copy(next(REF_BAG.glob("*.mcap")), nometa)
    refused(capsys, ["simulate", "nometa", "--out", "o.csv"], "has no metadata.yaml")
    pytest.importorskip("mcap")
    from mcap.writer import Writer

    with (work / "foreign.mcap").open("wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema(name="foxglove.Log", encoding="jsonschema", data=b'{"type": "object"}')
        cid = w.register_channel(topic="/log", message_encoding="json", schema_id=sid)
        for i in range(5):
            w.add_message(channel_id=cid, log_time=i, publish_time=i, data=b'{"i": 1}')
        w.finish()
    for cmd in (["simulate", "foreign.mcap", "--out", "o.csv"], ["validate", "foreign.mcap", "--quiet"]):
        refused(capsys, cmd, "only 'cdr' (ROS 2) can be read")
    assert not (work / "o.csv").exists()


def test_a_corrupt_mcap_chunk_is_blamed_on_the_file_without_warnings(work, capsys):
    mcap = next((work / "bag").glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    for k in range(len(data) // 3, len(data) // 3 + 64):
        data[k] ^= 0x5A
    mcap.write_bytes(bytes(data))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        line = refused(capsys, ["simulate", "bag", "--out", "o.csv"], "bag")
    assert "sample_index" not in line
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in caught]


def test_outputs_take_the_users_umask(work, capsys):
    old = os.umask(0o027)
    try:
        ok(capsys, ["simulate", "run.csv", "--out", "pred.csv"])
        ok(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", "v.json"])
        ok(capsys, ["simulate", "run.csv", "--out", "nb"])
    finally:
        os.umask(old)
    for p in ("pred.csv", "v.json", "nb/metadata.yaml", "nb/nb.mcap"):
        assert (work / p).stat().st_mode & 0o777 == 0o640, p
    assert (work / "nb").stat().st_mode & 0o777 == 0o750
    # hidden: only the manifests (beside each file, inside the directories), with the same mode
    assert sorted(str(p.relative_to(work)) for p in work.rglob(".*")) == [
        ".pred.csv.mr-strut-output.json", ".v.json.mr-strut-output.json", "nb/.mr-strut-output.json"]
    for p in work.rglob(".*"):
        assert p.stat().st_mode & 0o777 == 0o640, p


def test_campaign_csv_directory_force_only_over_its_own(work, capsys, monkeypatch):
    from mr_strut_model import excitation

    runs = [excitation.stationary(step_m=20e-3, hold_s=0.1), excitation.constant_velocity(0.1, 1.0, stroke_m=0.01)]
    monkeypatch.setattr(excitation, "paper_campaign", lambda: runs)
    old = os.umask(0o027)
    try:
        ok(capsys, ["campaign", "--out", "exc"])
    finally:
        os.umask(old)
    assert (work / "exc").stat().st_mode & 0o777 == 0o750
    assert all(f.stat().st_mode & 0o777 == 0o640 for f in (work / "exc").iterdir())
    names = sorted(p.name for p in (work / "exc").iterdir())
    refused(capsys, ["campaign", "--out", "exc"], "refusing to overwrite")
    ok(capsys, ["campaign", "--out", "exc", "--force"])
    assert sorted(p.name for p in (work / "exc").iterdir()) == names
    refused(capsys, ["campaign", "--out", "bag", "--force"], "not replaced")
    assert np.isfinite(read_columns(work / "exc" / f"{runs[0].name}.csv", ["time_s"])["time_s"]).all()


def test_the_twin_campaign_replaces_only_a_directory_of_its_own_bags(work, capsys):
    """mr_strut_hw.campaign --out: refused over anything but its own bags (before any recording)."""
    campaign = pytest.importorskip("mr_strut_hw.campaign")
    from mr_strut_model import outputs

    ours = work / "bags"
    ours.mkdir()
    shutil.copytree(REF_BAG, ours / REF_BAG.name)  # a bag the campaign generator wrote
    owner = outputs.owned_bag_directory(campaign.GENERATOR)
    assert owner(ours) is None
    (ours / "README.txt").write_text("mine\n")
    assert "README.txt" in owner(ours)
    (ours / "README.txt").unlink()
    shutil.copytree(work / "bag", ours / "simulated")
    (ours / "simulated" / "metadata.yaml").write_text(
        (ours / "simulated" / "metadata.yaml").read_text().replace("mr_strut_hw.campaign", "another tool"))
    assert "another tool" in owner(ours)
    before = snapshot(work)
    for argv, needle in ((["--out", "bags"], "refusing to overwrite"), (["--out", "bags", "--force"], "not replaced"),
                         (["--out", "run.csv", "--force"], "not a directory")):
        capsys.readouterr()
        assert campaign.main([*argv, "--tests", "quasi_steady_v0.1_i1", "--quiet"]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and needle in err and "Traceback" not in err, err
    assert snapshot(work) == before


# -- outputs and inputs that are not files ------------------------------------------------------
def test_devices_fifos_and_sockets_are_refused_as_outputs(work, capsys):
    """/dev/full (which grew the process to the memory limit with --force), a link to /dev/zero,
    a FIFO (which hung) and a socket: refused before anything is opened, --force or not."""
    (work / "zero.json").symlink_to("/dev/zero")
    os.mkfifo(work / "fifo.json")
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(work / "sock.csv"))
    try:
        for extra in ([], ["--force"]):
            refused(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", "/dev/full", *extra],
                    "/dev/full: is a character device; an output is a regular file or a directory")
            refused(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", "zero.json", *extra],
                    "zero.json: is a character device")
            refused(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", "fifo.json", *extra],
                    "fifo.json: is a FIFO")
            refused(capsys, ["simulate", "run.csv", "--out", "sock.csv", *extra], "sock.csv: is a socket")
            refused(capsys, ["report", "run.csv", "--out", "fifo.json", "--no-fit", "--quiet", *extra], "is a FIFO")
    finally:
        sock.close()
    assert sorted(p.name for p in work.iterdir()) == ["bag", "fifo.json", "run.csv", "sock.csv", "zero.json"]


def test_a_fifo_as_json_never_hangs(work):
    """As a separate process with a deadline: a writer that opened the FIFO would block for ever."""
    os.mkfifo(work / "v.json")
    proc = subprocess.run([sys.executable, "-m", "mr_strut_model.cli", "validate", "run.csv", "--no-fit", "--quiet",
                           "--json", "v.json", "--force"], cwd=work, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.strip() == "mr-strut validate: error: v.json: is a FIFO; an output " \
        "is a regular file or a directory, even with --force", proc.stderr


def test_devices_and_fifos_are_refused_as_inputs(work, capsys):
    """An input linking to /dev/zero gave MemoryError; a FIFO would be waited on."""
    (work / "zero.csv").symlink_to("/dev/zero")
    (work / "zero.yaml").symlink_to("/dev/zero")
    os.mkfifo(work / "pipe.csv")
    refused(capsys, ["simulate", "zero.csv", "--out", "o.csv"], "zero.csv: is a character device; an input is")
    refused(capsys, ["validate", "zero.csv", "--no-fit", "--quiet"], "zero.csv: is a character device")
    refused(capsys, ["validate", "/dev/zero", "--no-fit", "--quiet"], "/dev/zero: is a character device")
    refused(capsys, ["inspect", "pipe.csv"], "pipe.csv: is a FIFO")
    refused(capsys, ["simulate", "run.csv", "--out", "o.csv", "--params", "zero.yaml"], "zero.yaml: is a character")
    # inside a directory of runs too
    camp = work / "camp"
    camp.mkdir()
    shutil.copy(work / "run.csv", camp / "a.csv")
    (camp / "b.csv").symlink_to("/dev/zero")
    refused(capsys, ["validate", "camp", "--no-fit", "--quiet"], "b.csv: is a character device; a run is")
    assert not (work / "o.csv").exists()


# -- exit 2 or 130, not "internal error" --------------------------------------------------------
def test_bad_candidates_and_a_malformed_diagnosis_are_exit_2(work, capsys):
    refused(capsys, ["diagnose", "run.csv", "--quiet", "--candidates", "bogus"],
            "--candidates: unknown effect bogus (known: ")
    ok(capsys, ["validate", "run.csv", "--no-fit", "--quiet", "--json", "v.json"])
    v = json.loads((work / "v.json").read_text())
    # a diagnosis result of these runs (its ladder is theirs), but its verdict is a string
    diag = {"ladder": [{"model": "baseline", "effects": [], "nrmse": v["overall"]["nrmse"],
                        "parameters": v["parameters"]}], "candidates": [], "verdict": "minor_loss"}
    (work / "d.json").write_text(json.dumps(diag))
    refused(capsys, ["report", "run.csv", "d.json", "--out", "rep", "--quiet"],
            "d.json: not a diagnosis result as mr-strut diagnose --json writes it ('verdict' is str")
    diag["verdict"] = {"missing": "minor_loss", "ambiguous": []}
    (work / "d.json").write_text(json.dumps(diag))
    refused(capsys, ["report", "run.csv", "d.json", "--out", "rep", "--quiet"], "verdict.missing is not a list")
    diag["verdict"] = {"missing": [], "ambiguous": [{"effects": ["a"]}]}  # no separating_test
    (work / "d.json").write_text(json.dumps(diag))
    refused(capsys, ["report", "run.csv", "d.json", "--out", "rep", "--quiet"], "KeyError: 'separating_test'")
    assert not (work / "rep").exists()


def test_an_error_behind_an_interrupt_is_exit_130(capsys):
    """matplotlib, cut by SIGINT mid-draw, swallowed the KeyboardInterrupt and raised "Invalid
    bounding box" later, outside any except block: the command was interrupted, and says so."""
    import signal
    import time

    from mr_strut_model.cli import guarded

    def drawing() -> int:
        try:
            os.kill(os.getpid(), signal.SIGINT)
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:  # the handler runs at the next bytecode
                time.sleep(0.001)
        except KeyboardInterrupt:
            pass  # a library's own cleanup swallowed it
        raise ValueError("Invalid bounding box")

    capsys.readouterr()
    assert guarded("mr-strut report", drawing) == 130
    err = capsys.readouterr().err
    assert err == "mr-strut report: interrupted (SIGINT); no partial output left\n", err
    # the next command starts afresh: its own error is its own (exit 1 for a defect, not 130)
    assert guarded("mr-strut report", lambda: 1 // 0) == 1
    assert "internal error: ZeroDivisionError" in capsys.readouterr().err


# -- taken silently before: refused or noted -----------------------------------------------------
def test_swapped_pressure_columns_are_refused(work, capsys):
    cols = read_columns(work / "run.csv", MEASURED)
    cols["p_fluid_pa"], cols["p_gas_pa"] = cols["p_gas_pa"], cols["p_fluid_pa"]
    write_columns(work / "swapped.csv", cols)
    for argv in (["validate", "swapped.csv", "--no-fit", "--quiet"], ["diagnose", "swapped.csv", "--quiet"]):
        refused(capsys, argv, "swapped.csv: p_fluid_pa and p_gas_pa look swapped")
    ok(capsys, ["validate", "run.csv", "--no-fit", "--quiet"])  # as measured: taken


def test_absolute_pressures_are_noted_by_validate_and_simulate(work, capsys):
    cols = read_columns(work / "run.csv", MEASURED)
    for c in ("p_fluid_pa", "p_gas_pa"):
        cols[c] = cols[c] + 101325.0
    write_columns(work / "absolute.csv", cols)
    needle = "the pressures look absolute, logged as gauge (subtract p_atm_pa = 101325 Pa)"
    out = ok(capsys, ["validate", "absolute.csv", "--no-fit", "--quiet", "--json", "v.json"])
    assert needle in out
    assert any(needle in n for n in json.loads((work / "v.json").read_text())["notes"])
    out = ok(capsys, ["simulate", "absolute.csv", "--out", "pred.csv"])
    assert "note: absolute.csv: absolute: at rest at full extension p_fluid reads" in out and needle in out
    for argv in (["validate", "run.csv", "--no-fit", "--quiet"], ["simulate", "run.csv", "--out", "p2.csv"]):
        assert "look absolute" not in ok(capsys, argv)  # gauge, as documented: no note


def test_overlapping_recordings_are_refused(work, capsys):
    cols = read_columns(work / "run.csv", MEASURED)
    write_columns(work / "a.csv", {c: v[:1500] for c, v in cols.items()})
    write_columns(work / "b.csv", {c: v[1400:] for c, v in cols.items()})  # 100 samples again
    refused(capsys, ["validate", "a.csv", "b.csv", "--no-fit", "--quiet"],
            "b.csv: starts at 0.140000 s, 100 samples before a.csv ends (0.149900 s): the two recordings overlap")
    write_columns(work / "b.csv", {c: v[1500:] for c, v in cols.items()})  # split, no overlap: one run
    ok(capsys, ["validate", "a.csv", "b.csv", "--no-fit", "--quiet"])
    # the same times with other samples: a second source recording at once (two twins in
    # parallel, as the demo's campaign records), taken as it is
    other = {c: v[1400:].copy() for c, v in cols.items()}
    other["displacement_m"] = other["displacement_m"][::-1].copy()
    write_columns(work / "b.csv", other)
    ok(capsys, ["validate", "a.csv", "b.csv", "--no-fit", "--quiet"])
