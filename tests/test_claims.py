"""rcvbench.claims on hand-written results tables: the verdict rules, the pairing, the
errors, the report and the command."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest
from scipy import stats

from rcvbench import ablation, claims
from rcvbench.claims import (
    CONTRADICTED,
    INCONCLUSIVE,
    NOT_RUN,
    SUPPORTED,
    ClaimError,
    MatrixResults,
    PairedClaim,
    RankingClaim,
)
from rcvbench.errors import RcvbenchError

REPO = Path(__file__).resolve().parents[1]
ARCH = "model.architecture"
BACKEND = "model.backend"
CASCADE, PARALLEL = {ARCH: "cascade"}, {ARCH: "parallel"}
# Deterministic noise with mean exactly 0 over every even-length prefix.
NOISE = [1.0, -1.0, 2.5, -2.5, 0.5, -0.5, 3.0, -3.0, 1.5, -1.5, 2.0, -2.0, 0.8, -0.8, 1.2, -1.2]


def paired_claim(metric: str = "miou", **kw) -> PairedClaim:
    spec = dict(
        id="test-claim",
        title="cascade beats parallel",
        matrix="arch",
        quote="It can be seen that cascade significantly outperforms parallel.",
        where_in_paper="Sec. 6.1",
        metric=metric,
        better=CASCADE,
        worse=(PARALLEL,),
        paper=(("cascade", "91.7"), ("parallel", "76.3")),
        paper_effect="91.7 vs 76.3 (+15.4)",
    )
    return PairedClaim(**{**spec, **kw})


def ranking_claim(best="a", top=1, levels=("a", "b", "c", "d"), **kw) -> RankingClaim:
    spec = dict(
        id="test-ranking",
        title="a is best",
        matrix="bk",
        quote="a is the most accurate.",
        where_in_paper="Sec. 6.2",
        metric="score_acc_add_or_adds",
        axis=BACKEND,
        levels=levels,
        best=best,
        top=top,
    )
    return RankingClaim(**{**spec, **kw})


def arch_rows(n_obj: int, effect: float, noise: bool = True, seed: int = 0) -> pd.DataFrame:
    """Cascade and parallel on ``n_obj`` objects of very different difficulty: cascade =
    parallel + effect (+ zero-mean noise)."""
    rows = []
    for i in range(n_obj):
        obj = i + 1
        base = 20.0 + 7.0 * obj  # the object dominates the raw values
        for arch, value in (("parallel", base), ("cascade", base + effect)):
            jitter = NOISE[i] if noise and arch == "cascade" else 0.0
            rows.append({ARCH: arch, "obj_id": obj, "seed": seed, "miou": value + jitter})
    return pd.DataFrame(rows)


def verdict(claim, frame: pd.DataFrame, axes=None) -> claims.Verdict:
    r = claims.from_frame(claim.matrix, frame)
    if axes is not None:
        r = MatrixResults(r.name, r.matrix_file, frame, r.source, axes)
    return claims.evaluate_claim(claim, r)


# --- intervals ---------------------------------------------------------------------------------


def test_few_pairs_get_the_paired_t_interval():
    iv = claims.mean_interval([1.0, 2.0, 3.0, 4.0])
    half = stats.t.ppf(0.975, 3) * pd.Series([1.0, 2.0, 3.0, 4.0]).std() / 2.0
    assert iv.method == "paired t" and iv.n == 4
    assert iv.mean == pytest.approx(2.5)
    assert (iv.lo, iv.hi) == pytest.approx((2.5 - half, 2.5 + half))


def test_ten_or_more_pairs_get_a_seeded_bootstrap_interval_the_same_every_time():
    d = [3.0 + x for x in NOISE[:12]]
    first, again = claims.mean_interval(d), claims.mean_interval(d)
    assert first.method.startswith("paired bootstrap") and first.n == 12
    assert (first.lo, first.hi) == (again.lo, again.hi)
    assert first.lo < 3.0 < first.hi
    # about the t interval's width at this n (a percentile bootstrap is a little narrower)
    t_half = stats.t.ppf(0.975, 11) * pd.Series(d).std() / math.sqrt(12)
    assert 0.6 * t_half < (first.hi - first.lo) / 2 < 1.2 * t_half


def test_one_pair_has_no_interval_and_is_inconclusive():
    v = verdict(paired_claim(), arch_rows(1, effect=30.0))
    assert v.status == INCONCLUSIVE
    assert v.comparisons[0].interval.lo is None and "no interval" in v.reason


# --- paired claims -------------------------------------------------------------------------------


@pytest.mark.parametrize("n_obj", [6, 16], ids=["t", "bootstrap"])
@pytest.mark.parametrize(
    "effect, expected",
    [(6.0, SUPPORTED), (-6.0, CONTRADICTED), (0.0, INCONCLUSIVE)],
    ids=["clear-win", "clear-loss", "tie-with-noise"],
)
def test_paired_verdict_follows_the_side_of_zero_the_interval_lies_on(n_obj, effect, expected):
    v = verdict(paired_claim(), arch_rows(n_obj, effect))
    cmp = v.comparisons[0]
    assert v.status == expected, v.reason
    assert cmp.interval.n == n_obj and cmp.unpaired == 0
    assert cmp.interval.mean == pytest.approx(effect)
    assert cmp.interval.method == (
        "paired t" if n_obj < 10 else claims.mean_interval([0.0] * 10).method
    )


def test_lower_is_better_claims_count_a_smaller_value_as_the_win():
    frame = arch_rows(6, effect=-6.0).rename(columns={"miou": "converge_seconds"})
    v = verdict(paired_claim("converge_seconds", higher_is_better=False), frame)
    assert v.status == SUPPORTED


def test_every_pair_tied_at_zero_is_inconclusive_not_supported():
    frame = arch_rows(12, effect=0.0, noise=False).assign(miou=0.0)
    v = verdict(paired_claim(), frame)
    assert v.status == INCONCLUSIVE
    assert (v.comparisons[0].interval.lo, v.comparisons[0].interval.hi) == (0.0, 0.0)


def test_pairing_holds_other_axes_equal_where_unpaired_means_would_disagree():
    # cascade runs with the good loss only (as the real matrix excludes cascade + L_s);
    # parallel with both, and L_s is terrible. At equal loss cascade is 2 points *worse*.
    rows = []
    for obj in range(1, 7):
        for arch, loss, value in (
            ("parallel", "Lr+Lbce", 62.0),
            ("parallel", "Ls", 20.0),
            ("cascade", "Lr+Lbce", 60.0),
        ):
            rows.append(
                {
                    ARCH: arch,
                    "loss.name": loss,
                    "obj_id": obj,
                    "seed": 0,
                    "miou": value + NOISE[obj - 1] * 0.1,
                }
            )
    frame = pd.DataFrame(rows)
    naive = frame.groupby(ARCH)["miou"].mean()
    assert naive["cascade"] > naive["parallel"]  # unpaired: cascade looks better
    v = verdict(paired_claim(), frame)
    assert v.status == CONTRADICTED
    assert v.comparisons[0].interval.mean == pytest.approx(-2.0, abs=0.2)
    assert v.comparisons[0].unpaired == 6  # parallel + L_s has no cascade partner


def test_pairs_are_matched_by_object_and_seed_not_by_row_order():
    frame = pd.concat([arch_rows(6, 5.0, seed=0), arch_rows(6, 5.0, seed=1)])
    shuffled = frame.sample(frac=1.0, random_state=3)
    v = verdict(paired_claim(), shuffled)
    assert v.comparisons[0].interval.n == 12
    assert v.comparisons[0].interval.mean == pytest.approx(5.0)


def test_each_network_is_one_unit_whatever_evaluation_settings_its_cells_vary():
    on = arch_rows(6, 8.0).assign(**{"eval.icp": True})
    off = arch_rows(6, 6.0).assign(**{"eval.icp": False})
    frame = pd.concat([off, on]).assign(score_acc_add_or_adds=lambda f: f["miou"])
    miou = verdict(paired_claim("miou"), frame)
    score = verdict(paired_claim("score_acc_add_or_adds"), frame)
    assert miou.comparisons[0].interval.n == 6  # mIoU: the ICP-off twins only
    assert miou.comparisons[0].interval.mean == pytest.approx(6.0)
    assert any("ICP does not change miou" in n for n in miou.notes)
    # ADD(S) after each cell's ICP: both settings count, but an object's ICP-off and ICP-on
    # pairs share their networks, so the interval has 6 units (each the mean of its two), not 12
    assert score.comparisons[0].interval.n == 6
    assert score.comparisons[0].interval.mean == pytest.approx(7.0)
    trained = frame.assign(**{"train.lr": frame["eval.icp"].map({False: 1e-3, True: 1e-4})})
    trained = trained.drop(columns="eval.icp")  # a training axis: separate networks, 12 units
    assert verdict(paired_claim("score_acc_add_or_adds"), trained).comparisons[0].interval.n == 12


def test_several_worse_cells_are_averaged_within_a_pair_and_minus_makes_a_gap():
    # test VCS - train VCS at M = 1024 against its mean at 128 and 256
    rows = []
    for obj in range(1, 5):
        for m, vcs, train in ((1024, 50.0, 60.0), (128, 20.0, 58.0), (256, 30.0, 59.0)):
            rows.append(
                {
                    "data.n_foreground": m,
                    "obj_id": obj,
                    "seed": 0,
                    "vcs": vcs + NOISE[obj - 1],
                    "train_vcs": train,
                }
            )
    claim = paired_claim(
        "vcs",
        minus="train_vcs",
        matrix="votes",
        better={"data.n_foreground": 1024},
        worse=({"data.n_foreground": 128}, {"data.n_foreground": 256}),
    )
    v = verdict(claim, pd.DataFrame(rows))
    # (50 - 60) - mean((20 - 58), (30 - 59)) = -10 + 33.5, noise cancels in each pair
    assert v.comparisons[0].interval.mean == pytest.approx(23.5)
    assert v.status == SUPPORTED


def test_float_levels_match_as_the_matrix_wrote_them():
    rows = [
        {"loss.name": loss, "train.lr": lr, "obj_id": o, "seed": 0, "vcs": 10.0 * o + bonus}
        for o in range(1, 5)
        for lr in (0.001, 0.0001)
        for loss, bonus in (("Lr+Lbce", 3.0 + NOISE[o]), ("Leps+Lbce", 0.0))
    ]
    claim = paired_claim(
        "vcs",
        where={"train.lr": 1e-3},
        better={"loss.name": "Lr+Lbce"},
        worse=({"loss.name": "Leps+Lbce"},),
    )
    v = verdict(claim, pd.DataFrame(rows))
    assert v.comparisons[0].interval.n == 4


# --- ranking claims ------------------------------------------------------------------------------


def backend_rows(offsets: dict[str, float], n_obj: int = 12, noise: float = 1.0) -> pd.DataFrame:
    rows = []
    for i in range(n_obj):
        for j, (level, offset) in enumerate(offsets.items()):
            jitter = noise * NOISE[(i + 3 * j) % len(NOISE)]
            rows.append(
                {
                    BACKEND: level,
                    "obj_id": i + 1,
                    "seed": 0,
                    "score_acc_add_or_adds": 10.0 * (i + 1) + offset + jitter,
                }
            )
    return pd.DataFrame(rows)


def test_a_clear_best_is_supported_and_the_bootstrap_agrees():
    v = verdict(ranking_claim(), backend_rows({"a": 20.0, "b": 0.0, "c": 5.0, "d": -3.0}))
    assert v.status == SUPPORTED, v.reason
    assert v.share == pytest.approx(1.0) and v.units == 12
    assert all(c.side == 1 for c in v.comparisons) and len(v.comparisons) == 3
    assert v.comparisons[0].interval.confidence == pytest.approx(1 - 0.05 / 3)  # Bonferroni


def test_a_level_beaten_by_k_others_is_contradicted_for_the_top_k():
    v = verdict(ranking_claim(top=2), backend_rows({"a": 0.0, "b": 15.0, "c": 20.0, "d": -1.0}))
    assert v.status == CONTRADICTED, v.reason
    assert v.share == pytest.approx(0.0)


def test_second_place_clearly_is_supported_for_the_top_two():
    v = verdict(ranking_claim(top=2), backend_rows({"a": 10.0, "b": 20.0, "c": 0.0, "d": -5.0}))
    assert v.status == SUPPORTED, v.reason


def test_a_tie_with_noise_is_an_inconclusive_ranking():
    v = verdict(ranking_claim(), backend_rows({"a": 0.0, "b": 0.0, "c": 0.0, "d": 0.0}))
    assert v.status == INCONCLUSIVE, v.reason
    assert 0.0 <= v.share < 0.95


@pytest.mark.parametrize(
    "offsets, expected",
    [
        ({"a": 30.0, "b": 20.0, "c": 10.0, "d": 0.0}, SUPPORTED),
        ({"a": 30.0, "b": 20.0, "c": 0.0, "d": 10.0}, CONTRADICTED),
        ({"a": 30.0, "b": 20.0, "c": 10.0, "d": 10.0}, INCONCLUSIVE),
    ],
    ids=["in-order", "two-swapped", "two-tied"],
)
def test_an_order_claim_needs_every_adjacent_pair_in_order(offsets, expected):
    v = verdict(ranking_claim(best=None), backend_rows(offsets))
    assert v.status == expected, v.reason
    assert len(v.comparisons) == 6  # every pair of four levels


def test_an_exact_metric_ranks_on_two_objects():
    # parameter counts: the same on every object, so two objects already decide
    frame = backend_rows({"a": 1.0, "b": 2.0, "c": 3.0, "d": 4.0}, n_obj=2, noise=0.0)
    frame["params"] = frame[BACKEND].map({"a": 1e6, "b": 2e6, "c": 3e6, "d": 4e6})
    fewest = ranking_claim(metric="params", higher_is_better=False)
    assert verdict(fewest, frame).status == SUPPORTED
    reversed_order = ranking_claim(
        best=None, metric="params", higher_is_better=False, levels=("d", "c", "b", "a")
    )
    assert verdict(reversed_order, frame).status == CONTRADICTED


# --- errors and cells not run --------------------------------------------------------------------


def test_a_claim_naming_a_level_the_matrix_lacks_is_an_error_naming_claim_file_and_level():
    claim = paired_claim(worse=({ARCH: "pipeline"},))
    with pytest.raises(ClaimError) as e:
        verdict(claim, arch_rows(4, 5.0))
    msg = str(e.value)
    assert "test-claim" in msg and "ablations/arch.toml" in msg and "'pipeline'" in msg
    assert isinstance(e.value, RcvbenchError)


def test_a_claim_naming_an_axis_or_metric_the_results_lack_is_an_error():
    with pytest.raises(ClaimError, match=r"'loss\.name' is not an axis"):
        verdict(paired_claim(where={"loss.name": "Ls"}), arch_rows(4, 5.0))
    with pytest.raises(ClaimError, match=r"no column 'vcs'"):
        verdict(paired_claim("vcs"), arch_rows(4, 5.0))


def test_a_matrix_without_results_is_not_run_and_so_are_cells_not_run_yet():
    claim = paired_claim()
    (missing,) = claims.evaluate_claims({}, [claim])
    assert missing.status == NOT_RUN and "rcvbench ablate ablations/arch.toml" in missing.reason
    frame = arch_rows(4, 5.0)
    partly = verdict(claim, frame[frame[ARCH] == "cascade"], axes={ARCH: ("cascade", "parallel")})
    assert partly.status == NOT_RUN and "model.architecture = parallel" in partly.reason


def test_every_built_in_claim_names_axes_levels_and_metrics_its_matrix_file_has():
    metric_columns = {*ablation.METRICS, "score_acc_add_or_adds"}
    for claim in claims.CLAIMS:
        m = ablation.load_matrix(REPO / claim.matrix_file)
        assert m.name == claim.matrix
        assert claim.metric in metric_columns and (claim.minus or "miou") in metric_columns
        empty = pd.DataFrame(columns=[*m.axes, "obj_id", "seed", *metric_columns])
        r = MatrixResults(m.name, claim.matrix_file, empty, "(none)", m.axes)
        assert claims.evaluate_claim(claim, r).status == NOT_RUN  # names nothing it lacks


def test_results_of_cells_the_matrix_no_longer_has_are_left_out_or_flagged(tmp_path):
    m = ablation.load_matrix(REPO / "ablations/backends.toml")
    cell = ablation.expand(m)[0]
    row = {
        "cell_id": cell.cell_id,
        **{k: claims._norm(v) for k, v in cell.values.items()},
        "obj_id": 1,
        "seed": 0,
        "params": 1.0,
    }
    csv = tmp_path / "backends_results.csv"
    pd.DataFrame([row, {**row, "cell_id": "stale0000000"}]).to_csv(csv, index=False)
    _, r = claims.load_results(REPO / "ablations/backends.toml", overrides={"backends": csv})
    assert len(r.frame) == 1 and "left out 1 of 2 rows" in r.notes[0]
    pd.DataFrame([{**row, "cell_id": "stale0000000"}]).to_csv(csv, index=False)
    _, r = claims.load_results(REPO / "ablations/backends.toml", overrides={"backends": csv})
    assert len(r.frame) == 1 and "earlier version" in r.notes[0]


def test_a_partial_store_is_read_with_the_cells_only_the_committed_results_have(tmp_path):
    m = ablation.load_matrix(REPO / "ablations/backends.toml")
    cells = ablation.expand(m)[:3]
    rows = [
        {"cell_id": c.cell_id, **{k: claims._norm(v) for k, v in c.values.items()},
         "obj_id": 1, "seed": 0, "params": float(i)}
        for i, c in enumerate(cells)
    ]  # fmt: skip
    reports, store = tmp_path / "reports", tmp_path / "runs" / "backends"
    reports.mkdir()
    store.mkdir(parents=True)
    pd.DataFrame(rows).to_csv(reports / "backends_results.csv", index=False)  # all three
    pd.DataFrame([{**rows[1], "params": 10.0}]).to_parquet(store / "results.parquet")  # re-run
    _, r = claims.load_results(REPO / "ablations/backends.toml", tmp_path / "runs", reports)
    assert list(r.frame["cell_id"]) == [c.cell_id for c in cells]
    assert list(r.frame["params"]) == [0.0, 10.0, 2.0]  # the store's own result wins
    assert r.source == str(store / "results.parquet") and "2 cells from" in r.notes[0]


# --- the report and the command ---------------------------------------------------------------


def test_the_markdown_has_each_claims_sentence_verdict_effect_n_paper_numbers_and_source():
    r = claims.from_frame("arch", arch_rows(6, 6.0), source="reports/arch_results.csv")
    other = paired_claim(id="other-claim", matrix="elsewhere")
    verdicts = claims.evaluate_claims({"arch": r}, [paired_claim(), other])
    md = claims.claims_markdown(verdicts)
    assert "It can be seen that cascade significantly outperforms parallel." in md
    assert "**supported**" in md and "**not run**" in md
    assert "91.7 vs 76.3 (+15.4)" in md and "parallel 76.3" in md
    assert "+6.00 [" in md and "n = 6" in md
    assert "`reports/arch_results.csv`" in md
    assert md.count('<a id="') == 2


def test_main_reads_the_reports_results_prints_verdicts_and_writes_the_markdown(tmp_path, capsys):
    rows = []
    for obj in (7, 8):
        for b in ("pointnet2", "point_transformer", "lppf", "lfpfh", "dgcnn", "subdivnet"):
            for icp in (False, True):
                rows.append(
                    {
                        "model.backend": b,
                        "data.objects": f"[{obj}]",
                        "eval.icp": icp,
                        "obj_id": obj,
                        "seed": 0,
                        "params": 1e5 * len(b),
                        "score_acc_add_or_adds": 0.0,
                        "score_auc_adds": 5.0 + icp,
                        "train_seconds": 100.0 * len(b),
                    }
                )
    (tmp_path / "reports").mkdir()
    pd.DataFrame(rows).to_csv(tmp_path / "reports/backends_results.csv", index=False)
    out = tmp_path / "reports/claims.md"
    argv = [
        str(REPO / "ablations/backends.toml"),
        "--runs",
        str(tmp_path / "runs"),
        "--reports",
        str(tmp_path / "reports"),
        "--out",
        str(out),
    ]
    assert claims.main(argv) == 0
    printed = capsys.readouterr().out
    assert "icp-auc-backends" in printed and "cascade-miou" not in printed
    md = out.read_text()
    assert "backends_results.csv" in md and "ICP adds ADD-S AUC with every backend" in md
    assert "**supported**" in md  # ICP adds exactly one AUC point on each of 12 pairs


def test_main_reports_a_claim_error_in_one_line_and_exits_2(tmp_path, capsys):
    (tmp_path / "reports").mkdir()
    pd.DataFrame(
        [
            {
                "model.backend": "pointnet2",
                "data.objects": "[1]",
                "eval.icp": False,
                "obj_id": 1,
                "seed": 0,
            }
        ]
    ).to_csv(tmp_path / "reports/backends_results.csv")
    argv = [
        str(REPO / "ablations/backends.toml"),
        "--reports",
        str(tmp_path / "reports"),
        "--runs",
        str(tmp_path / "runs"),
        "--out",
        str(tmp_path / "claims.md"),
    ]
    assert claims.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no column" in err[0] and "backends" in err[0]
    assert not (tmp_path / "claims.md").exists()


def test_a_matrix_report_has_a_section_judging_only_its_own_claims_linked_to_claims_md():
    from rcvbench.claims.markdown import matrix_section

    frame = arch_rows(6, 8.0).assign(**{"loss.name": "Lr+Lbce", "eval.icp": False})
    frame = frame.assign(vcs=frame["miou"], score_acc_add_or_adds=frame["miou"], fps=1.0)
    axes = {ARCH: ("parallel", "cascade"), "loss.name": ("Ls", "Lr+Lbce"), "eval.icp": (False,)}
    md = matrix_section("cascade_vs_parallel", "ablations/cascade_vs_parallel.toml", frame, axes)
    assert md.startswith("## The paper's claims on these results")
    assert "[Cascade beats parallel in test mIoU](claims.md#cascade-miou)" in md
    assert "| **supported** |" in md and "n = 6" in md
    assert "radial_pair_loss" not in md  # another matrix's claims are not judged here
    assert matrix_section("keypoints", "ablations/keypoints.toml", frame, axes) is None
    # memory_mb is missing: that claim is named as not judged, the others still are
    assert "- not judged: claim cascade-memory" in md and "no column 'memory_mb'" in md
