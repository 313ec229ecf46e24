"""The paper's numbers shipped as package data equal the paper's LaTeX tables.

The truth is the paper's own text: a few rows of Tables I and II are embedded here verbatim and
parsed by this file's own reader (not the package's), and, where the paper's source is next to the
repository, both whole tables are parsed and every cell compared.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from fewshotgait.errors import FewShotGaitError
from fewshotgait.report import paper

# The test's own name mapping (the paper's -> fewshotgait's), written from the paper's table headers.
METHOD = {"MAML": "maml", "RI": "ri", "DE": "de", "TL": "tl", "SFT": "sft"}
METRIC = {"Gait Phase": "phase_accuracy", "Loc. Mode": "mode_accuracy", "Incline": "incline_rmse"}


def column_name(header: str) -> str:
    return "S" + header[len("Sub"):] if header.startswith("Sub") else header  # Sub04 -> S04


def header_columns(line: str) -> list[str]:
    return [column_name(name) for name in re.findall(r"\\textbf\{([^}]*)\}", line) if name != "Method"]


def row_cells(line: str) -> tuple[str, list[tuple[float, float]]]:
    """One LaTeX table row -> (paper method name, [(mean, half-width), ...])."""
    fields = [f.strip() for f in line.strip().rstrip("\\").strip().split("&")]
    name = fields[1].replace(r"\cellcolor{lightblue}", "").strip()
    cells = []
    for text in fields[2:]:
        mean, half = re.search(r"([0-9.]+)_\{\\pm\s*([0-9.]+)\}", text).groups()
        cells.append((float(mean), float(half)))
    return name, cells


def check_rows(table: str, metric: str, header: str, rows: str) -> int:
    reference = paper.load().tables[table]
    columns = header_columns(header)
    compared = 0
    for line in rows.strip().splitlines():
        name, cells = row_cells(line)
        assert len(cells) == len(columns), line
        for column, (mean, half) in zip(columns, cells):
            cell = reference.cell(metric, METHOD[name], column)
            assert cell is not None, (table, metric, name, column)
            assert (cell["mean"], cell["half_width"]) == (mean, half), (table, metric, name, column)
            compared += 1
    return compared


TABLE_I_HEADER = (r" & \textbf{Method} & \textbf{Sub01} & \textbf{Sub02} & \textbf{Sub03} & \textbf{Sub04} &"
                  r" \textbf{Sub05} & \textbf{Sub06} & \textbf{Sub07} & \textbf{Sub08} & \textbf{Sub09} &"
                  r" \textbf{Average} \\")
TABLE_II_HEADER = r" & \textbf{Method} & \textbf{LW} & \textbf{RA} & \textbf{RD} & \textbf{SA} & \textbf{SD}\\"


def test_table_i_rows_equal_the_paper_text():
    # Table I, gait phase: MAML (coloured, bold and underlined cells) and DE; mode: RI; incline: DE and SFT.
    compared = check_rows("subjects", "phase_accuracy", TABLE_I_HEADER, r"""
 & \cellcolor{lightblue}MAML & \cellcolor{lightblue}$\mathbf{0.84_{\pm 0.02}}$ & \cellcolor{lightblue}$\underline{0.86_{\pm 0.02}}$ & \cellcolor{lightblue}$\underline{0.85_{\pm 0.03}}$ & \cellcolor{lightblue}$\mathbf{0.88_{\pm 0.01}}$ & \cellcolor{lightblue}$\mathbf{0.87_{\pm 0.01}}$ & \cellcolor{lightblue}$\underline{0.84_{\pm 0.02}}$ & \cellcolor{lightblue}$\mathbf{0.86_{\pm 0.02}}$ & \cellcolor{lightblue}$\mathbf{0.84_{\pm 0.02}}$ &  \cellcolor{lightblue}$\mathbf{0.82_{\pm 0.03}}$ &\cellcolor{lightblue}$\mathbf{0.85_{\pm 0.01}}$ \\
 & DE & $0.75_{\pm 0.06}$ & $0.85_{\pm 0.02}$ & $0.79_{\pm 0.05}$ & $0.78_{\pm 0.03}$ & $0.81_{\pm 0.02}$ & $0.79_{\pm 0.03}$ & $0.80_{\pm 0.03}$ & $0.78_{\pm 0.03}$ & $0.68_{\pm 0.07}$ & $0.78_{\pm 0.02}$\\
""")
    compared += check_rows("subjects", "mode_accuracy", TABLE_I_HEADER, r"""
 & RI & $\mathbf{1.00_{\pm 0.00}}$ & $\mathbf{1.00_{\pm 0.00}}$ & $\mathbf{1.00_{\pm 0.00}}$ & $\underline{0.96_{\pm 0.01}}$ & $\underline{0.96_{\pm 0.08}}$ & $\mathbf{1.00_{\pm 0.00}}$ & $\mathbf{1.00_{\pm 0.00}}$ & $\mathbf{1.00_{\pm 0.00}}$ & $\mathbf{1.00_{\pm 0.00}}$ & $\underline{0.99_{\pm 0.01}}$ \\
""")
    compared += check_rows("subjects", "incline_rmse", TABLE_I_HEADER, r"""
 & DE & $7.52_{\pm 3.35}$ & $5.19_{\pm 1.29}$ & $9.18_{\pm 1.92}$ & $13.94_{\pm 4.73}$ & $6.97_{\pm 1.83}$ & $11.66_{\pm 3.61}$ & $9.94_{\pm 3.48}$ & $7.82_{\pm 2.05}$ & $12.26_{\pm 3.68}$ & $9.51_{\pm 1.11}$\\
 & SFT & $\mathbf{2.40_{\pm 0.65}}$ & $\mathbf{1.89_{\pm 0.34}}$ & $\mathbf{2.47_{\pm 0.39}}$ & $4.96_{\pm 1.75}$ & $\mathbf{2.60_{\pm 0.62}}$ & $\underline{3.13_{\pm 0.68}}$ & $4.21_{\pm 1.73}$ & $\mathbf{2.46_{\pm 0.40}}$ & $\mathbf{2.63_{\pm 0.47}}$  & $\underline{3.01_{\pm 0.35}}$ \\
""")
    assert compared == 5 * 10


def test_table_ii_rows_equal_the_paper_text():
    compared = check_rows("modes", "phase_accuracy", TABLE_II_HEADER, r"""
 & RI & $0.40_{\pm 0.01}$ & $0.38_{\pm 0.01}$ & $0.40_{\pm 0.00}$ & $0.28_{\pm 0.03}$ & $0.32_{\pm 0.03}$ \\
 & TL & \underline{$0.88_{\pm 0.01}$} & \underline{$0.85_{\pm 0.01}$} & \underline{$0.84_{\pm 0.01}$} & $\mathbf{0.85_{\pm 0.02}}$ & \underline{$0.81_{\pm 0.02}$} \\
""")
    compared += check_rows("modes", "mode_accuracy", TABLE_II_HEADER, r"""
 & DE & $0.49_{\pm 0.11}$ & $0.95_{\pm 0.02}$ & $0.62_{\pm 0.08}$ & $0.76_{\pm 0.09}$ & $0.82_{\pm 0.09}$  \\
""")
    compared += check_rows("modes", "incline_rmse", TABLE_II_HEADER, r"""
 & \cellcolor{lightblue}MAML & \cellcolor{lightblue}$2.18_{\pm 0.05}$ & \cellcolor{lightblue}$2.32_{\pm 0.05}$ & \cellcolor{lightblue}\underline{$2.31_{\pm 0.04}$} & \cellcolor{lightblue}$\mathbf{3.19_{\pm 0.13}}$ & \cellcolor{lightblue}$\mathbf{3.39_{\pm 0.21}}$ \\
""")
    assert compared == 4 * 5


def test_the_s3_averages_are_table_i_average_column():
    results = paper.load()
    assert results.s3_average("mode_accuracy", "ri") == {"mean": 0.99, "half_width": 0.01, "lo": 0.98, "hi": 1.0}
    assert results.s3_average("incline_rmse", "maml")["mean"] == 2.67
    assert results.s3_average("phase_accuracy", "fomaml") is None  # no paper row
    assert (results.calibration_seconds, results.steps, results.protocol) == (3.5, 4, "task")
    assert results.names["subjects"]["Sub07"] == "S07" and results.names["methods"]["SFT"] == "sft"


# --------------------------------------------------------------------------- the whole tables
PAPER_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "paper"


def latex_table(text: str, label: str) -> dict:
    """{(metric, paper method, column): (mean, half)} of the tabular before \\label{label}."""
    end = text.index(r"\label{" + label + "}")
    body = text[text.rindex(r"\begin{tabular}", 0, end):end]
    lines = body.splitlines()
    columns = header_columns(next(line for line in lines if r"\textbf{Method}" in line))
    out, metric = {}, None
    for line in lines:
        if r"\multirow" in line:
            title = re.search(r"\\makecell\{([^\\}]*)", line).group(1).strip()
            metric = next(v for k, v in METRIC.items() if title.startswith(k))
        elif line.strip().startswith("&") and r"\textbf{Method}" not in line:
            name, cells = row_cells(line)
            assert len(cells) == len(columns), line
            for column, cell in zip(columns, cells):
                out[(metric, name, column)] = cell
    return out


@pytest.mark.skipif(not PAPER_DIR.is_dir(), reason="the paper's LaTeX source is not beside this checkout")
@pytest.mark.parametrize("label, table, cells", [("tab: subject results", "subjects", 3 * 5 * 10),
                                                 ("tab: locmode results", "modes", 3 * 5 * 5)])
def test_every_cell_equals_the_paper_source(label, table, cells):
    source = next(PAPER_DIR.glob("*.tex")).read_text(encoding="utf-8")
    parsed = latex_table(source, label)
    assert len(parsed) == cells
    reference = paper.load().tables[table]
    shipped = {(metric, method, column): (cell["mean"], cell["half_width"])
               for metric, by_method in reference.cells.items() for method, row in by_method.items()
               for column, cell in row.items()}
    assert shipped == {(metric, METHOD[name], column): cell for (metric, name, column), cell in parsed.items()}


# ------------------------------------------------------------------------------- a broken file
def test_a_broken_reference_file_names_the_cell(tmp_path):
    from importlib.resources import files

    document = json.loads(files("fewshotgait").joinpath(paper.RESOURCE).read_text())
    document["tables"]["modes"]["cells"]["incline_rmse"]["tl"][3] = [6.03]
    path = tmp_path / "broken.json"
    path.write_text(json.dumps(document))
    with pytest.raises(FewShotGaitError, match=r"broken.json: table modes, incline_rmse, tl, SA: expected \[mean"):
        paper.load(path)
    del document["tables"]["modes"]["cells"]["incline_rmse"]["tl"]
    path.write_text(json.dumps(document))
    with pytest.raises(FewShotGaitError, match="table modes, incline_rmse: methods"):
        paper.load(path)
