"""`jaxscore sweep`: files written (valid PNG/SVG, CSV columns), one-line errors,
nothing partial on error."""

from __future__ import annotations

import csv
import xml.etree.ElementTree as ElementTree

import pytest

from jaxscore import cli


def _run(argv, capsys):
    code = cli.main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_px_sweep_writes_csv_png_svg(tmp_path, capsys):
    out = tmp_path / "results"
    code, stdout, _ = _run(["sweep", "px", "--out", str(out), "--points", "11"], capsys)
    assert code == 0
    for suffix in ("csv", "png", "svg"):
        path = out / f"px.{suffix}"
        assert f"wrote {path}" in stdout
        assert path.stat().st_size > 2000  # a real figure / table, not an empty file
    assert (out / "px.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    root = ElementTree.parse(out / "px.svg").getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    svg_text = (out / "px.svg").read_text()
    for label in ("finger position", "(m)", "left", "right", "finger"):  # axis label with unit, legend names contacts
        assert label in svg_text
    with open(out / "px.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 11
    expected = {"p_x_m", "crash", "engage_left", "engage_right", "engage_finger", "stick_finger", "slide_left", "slide_right",
                "worst", "worst_kind", "worst_contact", "all_positive"}
    assert expected <= set(rows[0])
    assert float(rows[0]["p_x_m"]) == pytest.approx(-0.5) and float(rows[-1]["p_x_m"]) == pytest.approx(0.5)
    assert float(rows[5]["engage_finger"]) == pytest.approx(10.0, abs=1e-9)
    assert rows[-1]["worst_kind"] == "engage" and rows[-1]["worst_contact"] == "left"  # disengages at the right corner


def test_float32_option(tmp_path, capsys):
    import jax

    before = jax.config.read("jax_enable_x64")
    code, _, _ = _run(["sweep", "px", "--out", str(tmp_path), "--points", "5", "--no-x64"], capsys)
    assert code == 0 and (tmp_path / "px.csv").exists()
    assert jax.config.read("jax_enable_x64") == before  # restored


@pytest.mark.parametrize(
    "argv,message",
    [
        (["sweep", "nope"], "invalid choice"),
        (["sweep", "px", "--points", "1"], "--points must be between 2"),
        (["sweep", "px", "--points", "x"], "invalid int value"),
        (["sweep", "grid", "--points", "100000"], "--points must be between 2"),
    ],
)
def test_bad_arguments_give_one_line_errors(argv, message, capsys, tmp_path):
    code, stdout, stderr = _run([*argv, "--out", str(tmp_path / "o")], capsys)
    assert code == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], stderr
    assert not (tmp_path / "o").exists()  # nothing written


def test_out_is_a_file_writes_nothing(tmp_path, capsys):
    target = tmp_path / "file.txt"
    target.write_text("keep")
    code, _, stderr = _run(["sweep", "px", "--out", str(target), "--points", "5"], capsys)
    assert code == 2 and "is not a directory" in stderr and len(stderr.strip().splitlines()) == 1
    assert target.read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]  # no staging leftovers
