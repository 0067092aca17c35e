"""CSV written by other labs' tools: what the reader accepts besides the documented form, and
what it still refuses (docs/formats.md, CSV; the workbench is tried on data
no one on this team generated)."""

import numpy as np
import pytest

from mr_strut_model.cli import main
from mr_strut_model.io_csv import DataError, read_run

HEADER = ["time_s", "displacement_m", "current_a", "p_fluid_pa", "p_gas_pa", "force_n"]


def _rows() -> list[list[str]]:
    t = np.arange(200) * 1e-4
    x = 0.01 + 0.02 * np.sin(2 * np.pi * 3.0 * t)
    v = 0.02 * 2 * np.pi * 3.0 * np.cos(2 * np.pi * 3.0 * t)
    p_gas = 1.5e6 + 5e4 * x
    # the fluid side above the gas side by a valve drop that grows with the velocity (Eq 6)
    cols = [t, x, np.full_like(t, 1.0), p_gas + 5e5 + 1e6 * v, p_gas, 1e4 * x]
    return [[repr(float(c[i])) for c in cols] for i in range(t.size)]


def _text(delim: str = ",", header: list[str] | None = None, eol: str = "\n") -> str:
    lines = [delim.join(header or HEADER)] + [delim.join(r) for r in _rows()]
    return eol.join(lines) + eol


VARIANTS = {
    "documented": _text(),
    "utf8_bom": "\ufeff" + _text(),                       # Excel's "CSV UTF-8"
    "crlf": _text(eol="\r\n"),
    "comment_preamble": "# rig B, strut 3\n# exported 2026-12-01\n\n" + _text(),
    "semicolon": _text(";"),
    "tab": _text("\t"),
    "quoted_header": _text(header=[f'"{h}"' for h in HEADER]),
    "spaces_after_delimiter": _text(", "),
    "trailing_delimiter": "\n".join(line + "," for line in _text().splitlines()) + "\n",
    # numpy.savetxt(..., delimiter=",", header=",".join(HEADER)) writes the header as a comment
    "savetxt_header": "# " + _text(),
    "savetxt_semicolon": "# " + _text(";"),
    # event markers among the data rows, as some loggers write them
    "comment_rows": "\n".join(_text().splitlines()[:40] + ["# trigger 1"] + _text().splitlines()[40:]
                              + ["# end of record", ""]),
}


@pytest.mark.parametrize("name", list(VARIANTS))
def test_other_tools_csv_reads_as_the_documented_form(tmp_path, name):
    ref_path = tmp_path / "ref.csv"
    ref_path.write_text(VARIANTS["documented"], newline="")
    path = tmp_path / f"{name}.csv"
    path.write_text(VARIANTS[name], newline="", encoding="utf-8")
    ref, run = read_run(ref_path), read_run(path)
    for ch in ("time_s", "displacement_m", "current_a", "p_fluid_pa", "p_gas_pa", "force_n"):
        np.testing.assert_array_equal(getattr(run, ch), getattr(ref, ch), err_msg=f"{name}: {ch}")


def test_inspect_names_only_real_columns(tmp_path, capsys):
    path = tmp_path / "bom_trailing.csv"
    path.write_text("\ufeff" + VARIANTS["trailing_delimiter"], newline="", encoding="utf-8")
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "columns: time_s, displacement_m, current_a, p_fluid_pa, p_gas_pa, force_n\n" in out
    assert "ignored columns" not in out


@pytest.mark.parametrize("text, needle", [
    ("time_s;displacement_m;current_a;p_fluid_pa;p_gas_pa\n0;0,5;1;2e6;2e6\n0,1;0,5;1;2e6;2e6\n",
     "row 1 column displacement_m: '0,5' is not a number"),   # decimal commas: refused, not misread
    ("# only a preamble\n\n", "empty file (no header row)"),
    ("# time_s,displacement_m,current_a,p_fluid_pa,p_gas_pa\n", "needs at least 2 data rows, has 0"),
    ("time_ms,displacement_m,current_a,p_fluid_pa,p_gas_pa\n0,0,1,2e6,2e6\n1,0,1,2e6,2e6\n",
     "missing column(s) time_s"),
    ("time_s,displacement_m,current_a,p_fluid_pa,p_gas_pa\n0,0,1,2e6,2e6\n0.1,0,1,2e6\n",
     "row 2 has 4 fields, header has 5"),
])
def test_what_is_still_refused(tmp_path, capsys, text, needle):
    path = tmp_path / "bad.csv"
    path.write_text(text, newline="")
    with pytest.raises(DataError) as exc:
        read_run(path)
    assert needle in str(exc.value) and str(path) in str(exc.value) and "\n" not in str(exc.value)
    assert main(["inspect", str(path)]) == 2
    assert needle in capsys.readouterr().err


def test_inspect_says_whether_the_workbench_takes_the_run(tmp_path, capsys):
    good = tmp_path / "good.csv"
    good.write_text(VARIANTS["documented"], newline="")
    in_mpa = tmp_path / "mpa.csv"  # readable, but the pressures are in MPa: inspect shows it, validate refuses
    in_mpa.write_text("\n".join([",".join(HEADER)] + [f"{k * 1e-4},0.01,1.0,2.0,1.5,100.0" for k in range(50)])
                      + "\n", newline="")
    assert main(["inspect", str(good), str(in_mpa)]) == 0
    out = capsys.readouterr().out
    assert out.count("workbench run: usable") == 1
    assert "workbench run: refused: column p_fluid_pa peaks at 2: looks like MPa or bar, expected gauge Pa" in out
    assert main(["validate", str(in_mpa)]) == 2
    assert "column p_fluid_pa peaks at 2: looks like MPa or bar" in capsys.readouterr().err
