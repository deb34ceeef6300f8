"""rcvbench.report on hand-written fixture results: golden Markdown/LaTeX, marks, CI, figures.

Regenerate the golden files (then read them!) with RCVBENCH_UPDATE_GOLDEN=1.
"""

import json
import math
import os
from pathlib import Path

import matplotlib
import pandas as pd
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after choosing the headless backend)

from rcvbench import ablation, columns, report
from rcvbench.report.tables import _marks

GOLDEN = Path(__file__).parent / "golden"
UPDATE = os.environ.get("RCVBENCH_UPDATE_GOLDEN") == "1"


def matrix(spec: dict) -> ablation.Matrix:
    return ablation.parse_matrix(spec, f"ablations/{spec['name']}.toml")


def rows_for(cells: list[dict], objects: list[int], value) -> pd.DataFrame:
    """One row per (cell, object): the cell's axis values + value(cell, obj) metrics."""
    out = []
    for i, cell in enumerate(cells):
        for obj in objects:
            out.append(
                {
                    "cell_id": f"cell{i:02d}",
                    "group": f"g{i:02d}",
                    **cell,
                    "seed": cell.get("seed", 0),
                    "obj_id": obj,
                    **value(cell, obj),
                }
            )
    return pd.DataFrame(out)


def timing(base: float) -> dict:
    stages = dict(
        t_segment_ms=base,
        t_sample_ms=1.0,
        t_regress_ms=base / 2,
        t_vote_ms=3.0,
        t_fit_ms=0.5,
        t_icp_ms=4.0,
    )
    return {**stages, "fps": 1000.0 / sum(stages.values())}


# --- the fixtures: results written by hand ------------------------------------------------------


def lmo_fixture():
    """cascade_vs_parallel-like, two seeds, objects 1 and 3 of the synthetic dataset."""
    m = matrix(
        {
            "name": "fixture_lmo",
            "description": "architecture x loss x ICP, two seeds",
            "preset": "ci",
            "benchmark": "lmo",
            "tables": [
                "e2evs2s_combined",
                "e2evs2s_occLINEMOD",
                "occLINEMOD",
                "results_mean",
                "descriptors_combined",
            ],
            "metrics": ["score_acc_add_or_adds", "miou"],
            "axes": {
                "model.architecture": ["parallel", "cascade"],
                "loss.name": ["Ls", "Lr+Lbce"],
                "eval.icp": [False, True],
                "seed": [0, 1],
            },
            "exclude": [{"model.architecture": "cascade", "loss.name": "Ls"}],
        }
    )
    # ADD(S) % by (architecture, loss); ICP adds 1.5, seed 1 adds 2, object 3 is 10 lower
    add_s = {("parallel", "Ls"): 40.0, ("parallel", "Lr+Lbce"): 55.0, ("cascade", "Lr+Lbce"): 70.0}
    miou = {("parallel", "Ls"): 60.0, ("parallel", "Lr+Lbce"): 72.0, ("cascade", "Lr+Lbce"): 90.0}
    cells = [
        {"model.architecture": a, "loss.name": lo, "eval.icp": icp, "seed": seed}
        for a, lo in add_s
        for icp in (False, True)
        for seed in (0, 1)
    ]

    def value(cell, obj):
        key = (cell["model.architecture"], cell["loss.name"])
        score = add_s[key] + 1.5 * cell["eval.icp"] + 2.0 * cell["seed"] - 10.0 * (obj == 3)
        return {
            "score_acc_add_or_adds": score,
            "miou": miou[key] - 5.0 * (obj == 3) + cell["seed"],
            "train_miou": miou[key] + 8.0,
            "vcs": miou[key] - 20.0,
            "train_vcs": miou[key] - 10.0,
            "memory_mb": 512.0 if key[0] == "parallel" else 700.0,
            "params": 44244 if key[0] == "parallel" else 88356,
            "symmetric": obj == 3,
            **timing(100.0 if key[0] == "parallel" else 130.0),
        }

    return m, rows_for(cells, [1, 3], value)


def ycb_fixture():
    """backends x ICP on a YCB-V root: objects by BOP id (1, 13 = bowl, 21 = foam brick)."""
    m = matrix(
        {
            "name": "fixture_ycbv",
            "description": "two backends x ICP on YCB-V",
            "preset": "ci",
            "benchmark": "ycbv",
            "dataset": "/data/bop/ycbv",
            "tables": [
                "results_mean",
                "descriptors_combined",
                "YCB",
                "ycb_descriptors",
                "convergenceTrainableParam",
                "occLINEMOD",
            ],
            "axes": {"model.backend": ["pointnet2", "lppf"], "eval.icp": [False, True]},
        }
    )
    cells = [
        {"model.backend": b, "eval.icp": icp}
        for b in ("pointnet2", "lppf")
        for icp in (False, True)
    ]

    def value(cell, obj):
        lift = (5.0 if cell["model.backend"] == "pointnet2" else 0.0) + 0.5 * cell["eval.icp"]
        return {
            "score_auc_adds": 85.0 + lift + obj / 10,
            "score_auc_add_or_adds": 80.0 + lift + obj / 10,
            "score_acc_add_or_adds": 60.0 + lift,
            "train_seconds": 30.0 + 20 * (lift < 5),
            "params": 44145 if cell["model.backend"] == "pointnet2" else 120000,
            **timing(90.0),
        }

    return m, rows_for(cells, [1, 13, 21], value)


def geo_fixture():
    m = matrix(
        {
            "name": "fixture_geo",
            "preset": "ci",
            "tables": ["geoLoss"],
            "axes": {"loss.name": ["Leps+Lbce", "Lr+Lbce"], "train.lr": [1e-3, 1e-4]},
        }
    )
    cells = [
        {"loss.name": lo, "train.lr": lr} for lo in ("Leps+Lbce", "Lr+Lbce") for lr in (1e-3, 1e-4)
    ]

    def value(cell, obj):
        rpl = cell["loss.name"] == "Lr+Lbce"
        return {
            "converge_seconds": 300.0 - 100 * rpl - 50 * (cell["train.lr"] > 5e-4),
            "vcs": 50.0 + 30 * rpl,
            "score_acc_add_or_adds": 40.0 + 25 * rpl,
            **timing(100.0),
        }

    return m, rows_for(cells, [1], value)


def votes_fixture():
    m = matrix(
        {
            "name": "fixture_votes",
            "preset": "ci",
            "tables": ["NoofVotes"],
            "axes": {"data.n_foreground": [128, 256, 512, 1024], "seed": [0, 1, 2]},
        }
    )
    cells = [{"data.n_foreground": n, "seed": s} for n in (128, 256, 512, 1024) for s in (0, 1, 2)]

    def value(cell, obj):
        k = math.log2(cell["data.n_foreground"])
        return {
            "train_vcs": 60 + 4 * k,
            "vcs": 50 + 3 * k + cell["seed"],
            "score_acc_add_or_adds": 30 + 2 * k - cell["seed"],
            **timing(100.0),
        }

    return m, rows_for(cells, [1], value)


FIXTURES = {
    "fixture_lmo": lmo_fixture,
    "fixture_ycbv": ycb_fixture,
    "fixture_geo": geo_fixture,
    "fixture_votes": votes_fixture,
}


# --- golden files ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(FIXTURES))
def test_report_equals_golden_markdown_and_latex(name):
    m, results = FIXTURES[name]()
    md, tex = report.render(m, results)
    for text, ext in ((md, "md"), (tex, "tex")):
        path = GOLDEN / f"report_{name}.{ext}"
        if UPDATE:
            path.parent.mkdir(exist_ok=True)
            path.write_text(text)
        assert text == path.read_text(), f"{path} differs (RCVBENCH_UPDATE_GOLDEN=1 rewrites)"


# --- what the golden files show, checked directly -----------------------------------------------


def test_best_and_second_best_are_marked_like_the_paper():
    m, results = lmo_fixture()
    md, tex = report.render(m, results)
    # cascade + ICP: (70 + 1.5 + 60 + 1.5 + 2 * 1) / 2 objects, averaged over seeds 0 and 1
    assert "| ours | **67.5 ± 12.7** |" in md
    assert "| ours | <u>66.0 ± 12.7</u> |" in md  # cascade without ICP: second best
    assert r"\textbf{67.5 $\pm$ 12.7}" in tex and r"\underline{66.0 $\pm$ 12.7}" in tex
    # the paper's own marks stay on its lines
    assert "| paper | **74.5** | 25.1 GB | 3.76M | 15 |" in md
    assert r"\underline{73.7}" in tex


def test_synthetic_objects_are_mapped_and_said_so():
    m, results = lmo_fixture()
    md, _ = report.render(m, results)
    assert "NOT LM-O's" in md and "obj_1 beside ape, obj_3 beside can" in md
    assert "| ape / ours obj_1 | can / ours obj_3* | cat / ours - |" in md


def test_real_dataset_objects_go_by_bop_id():
    m, results = ycb_fixture()
    assert report.column_objects(m, results)[:2] == [1, 2]
    md, _ = report.render(m, results)
    assert "occLINEMOD" not in md  # an LM-O table has no place in a YCB-V report
    lines = md.splitlines()
    paper_line = lines.index(
        next(x for x in lines if x.startswith("| No | ADD-S AUC | PointNet++"))
    )
    cells = [c.strip() for c in lines[paper_line + 1].strip("|").split("|")]
    assert cells[3] == "ours"
    # 002 (id 1) = 85 + 5 + 0.1; 003 (id 2) absent; 024 bowl (id 13) = 91.3; mean of 3 objects
    assert cells[4:6] == ["**90.1**", "-"] and cells[16] == "**91.3**" and cells[-1] == "**91.2**"


def test_ci95_is_the_student_t_half_width():
    s = report.ci95([1.0, 2.0, 3.0])
    assert s.mean == 2.0 and s.n == 3
    assert s.half == pytest.approx(4.302653 / math.sqrt(3), rel=1e-6)
    assert report.ci95([5.0]) == report.Stat(5.0, 0.0, 1)


def test_marks_rules():
    stat = report.Stat
    assert _marks([stat(1), stat(3), stat(2), None], 1) == ["", "best", "second", ""]
    assert _marks([stat(1), stat(3), stat(2)], -1) == ["best", "", "second"]
    assert _marks([stat(3), stat(3), stat(2)], 1) == ["best", "best", "second"]
    assert _marks([stat(3), None], 1) == ["", ""]  # one value: nothing to compare
    assert _marks([stat(1), stat(2)], 0) == ["", ""]


def test_write_report_makes_files_and_figures(tmp_path):
    m, results = votes_fixture()
    store = tmp_path / "store"
    history = {
        "obj_000001": {
            "ed_s": [
                {"epoch": 0, "score": 0.5, "train_loss": 1.0},
                {"epoch": 1, "score": None, "train_loss": 0.5},
            ]
        }
    }
    (store / "train" / "g00").mkdir(parents=True)
    (store / "train" / "g00" / "history.json").write_text(json.dumps(history))
    m = ablation.Matrix(**{**m.__dict__, "record": True})
    files = report.write_report(m, results, tmp_path / "reports", store_root=store)
    assert files.markdown.read_text().startswith("# fixture_votes")
    assert files.latex.read_text() == report.render(m, results)[1]
    names = sorted(p.name for p in files.figures)
    assert names == sorted(
        f"{f}.{e}"
        for f in ("per_object", "runtime", "votes", "training_curves")
        for e in ("png", "pdf")
    )
    for p in files.figures:
        assert p.stat().st_size > 1000
    assert files.notes == ["snapshots: no recorded cell (set record = true in the matrix)"]
    assert "![votes](fixture_votes_figures/votes.png)" in files.markdown.read_text()


def test_the_report_keeps_the_results_it_was_built_from_as_csv(tmp_path):
    m, results = geo_fixture()
    results["vcs"] += 1 / 3  # digits the tables round away
    files = report.write_report(m, results, tmp_path / "reports", figures=False)
    assert files.results == tmp_path / "reports" / "fixture_geo_results.csv"
    back = pd.read_csv(files.results)
    assert list(back.columns) == list(results.columns)
    assert list(back["cell_id"]) == list(results["cell_id"])
    for col in ("score_acc_add_or_adds", "converge_seconds", "vcs"):  # unrounded, unlike the tables
        assert back[col].tolist() == pytest.approx(results[col].tolist(), rel=1e-12)


def test_training_curves_are_labelled_by_what_each_group_trains(tmp_path):
    cells = [
        {"cell_id": "a", "group": "g1", "values": {"model.architecture": "cascade", "eval.icp": 0}},
        {"cell_id": "b", "group": "g1", "values": {"model.architecture": "cascade", "eval.icp": 1}},
        {"cell_id": "c", "group": "g2", "values": {"model.architecture": "parallel"}},
        {"cell_id": "d", "group": "g3", "values": {"eval.icp": True}},
        {"cell_id": "e", "group": "g4", "values": {"data.objects": [2], "loss.name": "Ls"}},
    ]
    (tmp_path / "cells.json").write_text(json.dumps(cells))
    assert report.training_variants(tmp_path) == {
        "g1": "cascade", "g2": "parallel", "g3": "all", "g4": "Ls"}  # fmt: skip
    assert report.training_variants(tmp_path / "elsewhere") == {}


def geo_matrix_file(tmp_path: Path) -> Path:
    """geo_fixture's matrix as a file, for the CLI."""
    path = tmp_path / "fixture_geo.toml"
    path.write_text(
        'name = "fixture_geo"\npreset = "ci"\ntables = ["geoLoss"]\n'
        '[axes]\n"loss.name" = ["Leps+Lbce", "Lr+Lbce"]\n"train.lr" = [1e-3, 1e-4]\n'
    )
    return path


def test_cli_report_writes_files_or_says_what_is_missing(tmp_path, capsys):
    from rcvbench import cli

    m, results = geo_fixture()
    path = geo_matrix_file(tmp_path)
    args = [str(path), "--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "reports")]
    assert cli.main(["report", *args]) == 2
    assert "no results; run `rcvbench ablate" in capsys.readouterr().err
    (tmp_path / "runs" / "fixture_geo").mkdir(parents=True)
    # the fixture's rows are in the matrix's cell order: give them the real cell ids
    ids = [c.cell_id for c in ablation.expand(ablation.load_matrix(path))]
    results["cell_id"] = results["cell_id"].map({f"cell{i:02d}": cid for i, cid in enumerate(ids)})
    results.to_parquet(tmp_path / "runs" / "fixture_geo" / "results.parquet")
    assert cli.main(["report", *args, "--no-figures"]) == 0
    md = (tmp_path / "reports" / "fixture_geo.md").read_text()
    assert (
        "### geoLoss" in md and "| ours | 250.0 s | 300.0 s | **150.0 s** | <u>200.0 s</u> |" in md
    )
    assert "partial run" not in md


def test_a_partial_or_edited_run_is_reported_as_such(tmp_path, capsys):
    from rcvbench import cli

    m, results = geo_fixture()
    path = geo_matrix_file(tmp_path)
    ids = [c.cell_id for c in ablation.expand(ablation.load_matrix(path))]
    # two cells done, and one row of a cell the matrix no longer has (it was edited)
    results["cell_id"] = results["cell_id"].map({"cell00": ids[0], "cell01": ids[1]})
    results["cell_id"] = results["cell_id"].fillna("0123456789ab")
    results = results.iloc[:3]
    (tmp_path / "runs" / "fixture_geo").mkdir(parents=True)
    results.to_parquet(tmp_path / "runs" / "fixture_geo" / "results.parquet")
    args = [str(path), "--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "reports")]
    assert cli.main(["report", *args, "--no-figures"]) == 0
    err = capsys.readouterr().err
    assert "left out 1 cells that" in err and "0123456789ab" in err
    md = (tmp_path / "reports" / "fixture_geo.md").read_text()
    assert "**A partial run: 2 of the matrix's 4 cells have results**" in md
    assert "0123456789ab" not in md
    assert "|  | ours | **250.0 s** | <u>300.0 s</u> | - | - |" in md


def test_a_store_that_reran_part_of_a_matrix_keeps_the_committed_results_of_the_rest(
    tmp_path, capsys
):
    """A store on a new machine re-ran one cell: the report keeps the other cells from the
    committed <matrix>_results.csv (the store's own cell wins), unless --store-only."""
    from rcvbench import cli

    m, results = geo_fixture()
    path = geo_matrix_file(tmp_path)
    ids = [c.cell_id for c in ablation.expand(ablation.load_matrix(path))]
    results["cell_id"] = results["cell_id"].map({f"cell{i:02d}": cid for i, cid in enumerate(ids)})
    reports = tmp_path / "reports"
    reports.mkdir()
    results.to_csv(reports / "fixture_geo_results.csv", index=False)  # all four, committed
    args = [str(path), "--runs", str(tmp_path / "runs"), "--out", str(reports), "--no-figures"]
    assert cli.main(["report", *args]) == 0  # no store at all: the committed results alone
    md = (reports / "fixture_geo.md").read_text()
    assert "4 of the 4 cells are the committed `fixture_geo_results.csv`'s" in md
    assert "| ours | 250.0 s | 300.0 s | **150.0 s** | <u>200.0 s</u> |" in md

    rerun = results.iloc[:1].copy()
    rerun["converge_seconds"] = 100.0
    (tmp_path / "runs" / "fixture_geo").mkdir(parents=True)
    rerun.to_parquet(tmp_path / "runs" / "fixture_geo" / "results.parquet")
    capsys.readouterr()
    assert cli.main(["report", *args]) == 0
    assert "3 cells kept from" in capsys.readouterr().err
    md = (reports / "fixture_geo.md").read_text()
    assert "3 of the 4 cells are the committed" in md and "partial run" not in md
    assert "| ours | **100.0 s** | 300.0 s | <u>150.0 s</u> | 200.0 s |" in md
    written = pd.read_csv(reports / "fixture_geo_results.csv")
    assert list(written["cell_id"]) == ids  # the matrix's order, the re-run cell the store's
    assert list(written["converge_seconds"]) == [100.0, 300.0, 150.0, 200.0]

    assert cli.main(["report", *args, "--store-only"]) == 0
    md = (reports / "fixture_geo.md").read_text()
    assert "**A partial run: 1 of the matrix's 4 cells have results**" in md
    assert "committed" not in md


def test_regenerating_a_report_removes_the_figures_it_no_longer_makes(tmp_path):
    m, results = votes_fixture()
    fig_dir = tmp_path / "reports" / "fixture_votes_figures"
    fig_dir.mkdir(parents=True)
    for name in ("snapshot_good.png", "snapshot_good.pdf", "notes.txt"):
        (fig_dir / name).write_text("from an earlier report")
    files = report.write_report(m, results, tmp_path / "reports")
    assert sorted(p.name for p in fig_dir.iterdir()) == sorted(
        [p.name for p in files.figures] + ["notes.txt"]
    )
    assert "snapshot_good" not in files.markdown.read_text()


def test_our_symmetric_objects_are_starred_in_per_object_headers():
    m, results = lmo_fixture()
    assert report.symmetric_objects(results) == {3}
    assert report.symmetric_objects(results.drop(columns="symmetric")) == set()
    md, _ = report.render(m, results)
    assert "| ape / ours obj_1 | can / ours obj_3* |" in md


def test_geo_loss_prints_metrics_as_rows_like_the_paper():
    m, results = geo_fixture()
    md, tex = report.render(m, results)
    assert "| Loss | source | L_eps + L_bce |  | L_r + L_bce |  |" in md
    assert "| initial learning rate |  | 0.001 | 0.0001 | 0.001 | 0.0001 |" in md
    # marks along each metric line: lowest time, highest VCS and ADD(S)
    assert "| convergence time | paper | 5h | 8h | **3h** | <u>4h</u> |" in md
    assert "| VCS | paper | 45% | 87% | <u>90%</u> | **94%** |" in md
    assert "|  | ours | <u>40.0</u> | <u>40.0</u> | **65.0** | **65.0** |" in md
    assert "Transposed" not in md and "seconds until the best epoch" in md
    assert r"\multicolumn{2}{c|}{$\mathcal{L}_{\epsilon}+\mathcal{L}_{bce}$}" in tex
    assert r"\begin{tabular}{l|l|c|c|c|c}" in tex


def test_the_good_snapshot_comes_from_the_first_recorded_cell_with_a_correct_frame(tmp_path):
    import pandas as pd

    frames = {  # cell -> (add, correct, correct_icp) per frame; "c" is not recorded
        "a": ([0.3, 0.9, 0.2], [False] * 3, [False] * 3),
        "c": ([0.1], [True], [True]),
        "d": ([0.5, 0.4, 0.01], [False, False, True], [False, False, True]),
        "b": ([0.5, 0.01, 0.02], [False, False, True], [False, True, True]),
    }
    # d's correct frame 2 lies past its 3D detail (its first two frames; b keeps the default)
    record = {"detail_first": 2, "detail_worst": 0}
    cells = [{"cell_id": c, "config": {"record": record}} for c in "acd"]
    # e details no first or worst frame, only its best one by ADD(S) after ICP: frame 2
    frames["e"] = ([0.5, 0.4, 0.3], [False] * 3, [False, True, True])
    record = {"detail_first": 0, "detail_worst": 0, "detail_best": 1}
    cells.append({"cell_id": "e", "config": {"record": record}})
    (tmp_path / "cells.json").write_text(json.dumps(cells))
    for cell, (add, correct, correct_icp) in frames.items():
        d = tmp_path / "cells" / cell
        d.mkdir(parents=True)
        rows = {"add": add, "correct": correct, "correct_icp": correct_icp}
        rows |= {"add_s": add, "add_s_icp": [0.5, 0.2, 0.1], "icp": [True] * 3}
        pd.DataFrame({k: v[: len(add)] for k, v in rows.items()}).to_parquet(d / "results.parquet")
        if cell != "c":
            (d / "recording.rrd").write_bytes(b"")
    results = pd.DataFrame({"cell_id": ["a", "c", "d", "b"]})
    assert report.snapshot_picks(tmp_path, results) == {"failed": ("a", 1), "good": ("b", 1)}
    assert report.snapshot_picks(tmp_path, results[results.cell_id == "a"]) == {"failed": ("a", 1)}
    results = pd.DataFrame({"cell_id": ["e", "b"]})
    assert report.snapshot_picks(tmp_path, results) == {"failed": ("e", 0), "good": ("e", 2)}


def test_a_matrix_without_paper_tables_claims_no_paper_comparison():
    m, results = votes_fixture()
    m = ablation.Matrix(**{**m.__dict__, "tables": ()})
    text = "\n".join(report.header_lines(m, results))
    assert "no paper table" in text
    assert "paper's published numbers" not in text and "beside" not in text


def test_means_of_a_partial_run_cover_only_the_objects_every_row_has():
    m, results = ycb_fixture()
    # lppf has finished object 1 only, pointnet2 all three (1, 13, 21)
    partial = results[(results["model.backend"] == "pointnet2") | (results["obj_id"] == 1)]
    md, tex = report.render(m, partial)
    combined = md.split("### descriptors_combined")[1].split("###")[0]
    note = (
        "Ours, over objects: only those every row of ours has results for (obj_1); "
        "the rows have different objects (a partial run)."
    )
    assert f"_{note}_" in combined and f"% {note}" in tex
    # pointnet2 without ICP over object 1 alone: ADD-S AUC 85 + 5 + 0.1 (not 91.2 over all)
    assert "|  |  | ours | - | <u>90.1</u> | <u>85.1</u> |" in combined
    full, _ = report.render(m, results)
    assert "a partial run" not in full.split("### descriptors_combined")[1].split("###")[0]
    assert "|  |  | ours | - | <u>91.2</u> | <u>86.2</u> |" in full


def test_per_object_bars_are_one_series_per_variant_when_objects_are_an_axis():
    rows = [
        {"cell_id": f"{b}{o}{icp}", "data.objects": [o], "model.backend": b, "eval.icp": icp,
         "obj_id": o, "score_acc_add_or_adds": 10.0 * o + icp}
        for b in ("pointnet2", "lppf") for o in (1, 2) for icp in (False, True)
    ]  # fmt: skip
    rows.append({**rows[0], "cell_id": "seed1", "score_acc_add_or_adds": 20.0})  # a second seed
    results = pd.DataFrame(rows)
    series = report.per_object_series(results, ["data.objects", "model.backend", "eval.icp"])
    assert list(series) == [
        "backend=pointnet2, icp=False",
        "backend=pointnet2, icp=True",
        "backend=lppf, icp=False",
        "backend=lppf, icp=True",
    ]
    assert series["backend=pointnet2, icp=False"] == {1: 15.0, 2: 20.0}
    assert series["backend=lppf, icp=True"] == {1: 11.0, 2: 21.0}


# --- figures stay readable however many series a matrix has ---------------------------------


def _png_height(path: Path) -> int:
    from PIL import Image

    with Image.open(path) as im:
        return im.size[1]


def _legend_texts(fig) -> list[str]:
    return [t.get_text() for legend in fig.legends for t in legend.get_texts()]


def backends_like_store(root: Path, backends: int, objects: int = 8, epochs: int = 5) -> Path:
    """A run store shaped like ablations/backends.toml: objects x backends x ICP cells, one
    training group per (object, backend), ED_S and ED_M histories."""
    cells, names = [], [f"backend{b:02d}" for b in range(backends)]
    for o in range(1, objects + 1):
        for b in names:
            group = f"g_{b}_{o}"
            for icp in (False, True):
                values = {"data.objects": [o], "model.backend": b, "eval.icp": icp}
                cells.append({"cell_id": f"{group}_{icp}", "group": group, "values": values})
            history = {
                f"obj_{o:06d}": {
                    net: [
                        {"epoch": e, "score": 0.1 * e + 0.01 * o, "train_loss": 1.0 / (e + 1)}
                        for e in range(epochs)
                    ]  # fmt: skip
                    for net in ("ed_s", "ed_m")
                }
            }
            (root / "train" / group).mkdir(parents=True)
            (root / "train" / group / "history.json").write_text(json.dumps(history))
    (root / "cells.json").write_text(json.dumps(cells))
    return root


def runtime_results(variants: int, objects: int = 8, icps=(False, True)):
    rows = [
        {"cell_id": f"c{v}_{o}_{icp}", "data.objects": json.dumps([o]), "model.backend": f"b{v}",
         "eval.icp": icp, "obj_id": o, **timing(10.0 + v)}
        for v in range(variants) for o in range(1, objects + 1) for icp in icps
    ]  # fmt: skip
    return ["data.objects", "model.backend", "eval.icp"], pd.DataFrame(rows)


def test_training_curves_of_the_backends_matrix_have_a_line_per_backend(tmp_path):
    store = backends_like_store(tmp_path / "store", backends=6)  # 48 groups, 96 curves
    fig = report.training_figure(store)
    assert sorted(_legend_texts(fig)) == [f"backend{b:02d}" for b in range(6)]
    assert [ax.get_ylabel().split("\n")[0] for ax in fig.axes[::2]] == ["ED_S", "ED_M"]
    plt.close(fig)
    paths = report.fig_training(store, tmp_path / "figs")
    assert _png_height(paths[0]) <= report.MAX_HEIGHT_IN * 120


def test_training_curves_legend_stays_bounded_with_many_variants(tmp_path):
    store = backends_like_store(tmp_path / "store", backends=40, objects=2)
    fig = report.training_figure(store)
    texts = _legend_texts(fig)
    assert len(texts) == report.MAX_LEGEND
    assert texts[-1] == f"{40 - report.MAX_LEGEND + 1} more variants"
    assert fig.get_size_inches()[1] <= report.MAX_HEIGHT_IN
    plt.close(fig)


def test_runtime_has_a_bar_per_variant_not_per_cell_and_a_bounded_height(tmp_path):
    axes, results = runtime_results(variants=6)  # backends: 96 cells, 12 variants
    series = report.runtime_series(results, axes)
    assert len(series) == 12 and list(series.index[:2]) == [
        "backend=b0, icp=False", "backend=b0, icp=True"]  # fmt: skip
    assert series["t_segment_ms"].iloc[0] == pytest.approx(10.0)  # mean over the objects
    (png, _pdf) = report.fig_runtime(results, axes, tmp_path)
    assert _png_height(png) < 600  # was 3030 px with a bar per cell
    n = report.MAX_BARS * report.MAX_BAR_COLUMNS + 10  # more variants than any matrix has
    axes, results = runtime_results(variants=n, objects=1, icps=(False,))
    fig = report.runtime_figure(results, axes)
    assert fig.get_size_inches()[1] <= report.MAX_HEIGHT_IN
    assert len(fig.axes) == report.MAX_BAR_COLUMNS
    assert sum(len(ax.get_yticks()) for ax in fig.axes) == n  # every variant, in 3 panels
    plt.close(fig)


def test_per_object_legend_stays_bounded(tmp_path):
    rows = [
        {"cell_id": f"{b}{o}", "data.objects": [o], "model.backend": f"b{b:02d}", "obj_id": o,
         "score_acc_add_or_adds": float(b)}
        for b in range(30) for o in (1, 2)
    ]  # fmt: skip
    m = matrix({"name": "many", "preset": "ci",
                "axes": {"data.objects": [[1], [2]], "model.backend": ["pointnet2"]}})  # fmt: skip
    fig = report.per_object_figure(m, pd.DataFrame(rows), ["data.objects", "model.backend"])
    texts = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert len(texts) == report.MAX_LEGEND + 1  # + the paper's markers
    assert f"{30 - report.MAX_LEGEND + 1} more variants" in texts
    plt.close(fig)


# --- results of an older rcvbench ---------------------------------------------------------------


def test_results_under_the_old_accuracy_names_read_as_the_current_ones(tmp_path):
    m, results = ycb_fixture()
    old = results.rename(columns={v: k for k, v in columns.LEGACY.items() if v in results})
    assert "score_adds_auc" in old.columns and "score_auc_adds" not in old.columns
    old.to_csv(tmp_path / "old_results.csv", index=False)
    old.to_parquet(tmp_path / "results.parquet", index=False)
    for path in (tmp_path / "old_results.csv", tmp_path / "results.parquet"):
        back = report.read_results(path)
        assert set(columns.SCORES) <= set(back.columns)
        assert not set(columns.LEGACY) & set(back.columns)
        assert report.render(m, back) == report.render(m, results)
