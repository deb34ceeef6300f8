"""rcvbench.columns: one spelling of ADD(S) and ADD-S everywhere, old names still read."""

from __future__ import annotations

import pandas as pd

from rcvbench import ablation, columns, evaluate


def test_add_or_adds_and_adds_keys_differ_by_more_than_an_underscore():
    assert columns.AUC_ADD_OR_ADDS == "auc_add_or_adds" and columns.AUC_ADDS == "auc_adds"
    assert columns.SCORES == ("score_acc_add_or_adds", "score_auc_adds", "score_auc_add_or_adds")
    assert set(columns.SUMMARY_ACCURACY) <= set(ablation.METRICS)
    assert set(columns.SCORES) <= set(ablation.METRICS)
    assert not set(columns.LEGACY) & set(ablation.METRICS)


def test_the_summary_writes_the_declared_keys():
    row = {"obj_id": 1, "add": 0.0, "adds": 0.0, "add_s": 0.0, "add_icp": 0.0, "adds_icp": 0.0,
           "add_s_icp": 0.0, "correct": True, "correct_icp": True, "icp": True, "miou": 1.0,
           "vcs": 1.0, "kp_err_mm": 0.0, "failed": False, "t_total": 0.1,
           **{f"t_{s}": 0.0 for s in evaluate.STAGES}}  # fmt: skip
    summary = evaluate.summarise([row])["objects"]["1"]
    assert set(columns.SUMMARY_ACCURACY) <= set(summary)
    assert not set(columns.LEGACY) & set(summary)


def test_an_old_summary_upgrades_to_the_current_names():
    old = {"add_s_acc": 50.0, "adds_auc": 80.0, "add_s_auc": 70.0, "add_s_auc_icp": 75.0, "n": 2}
    assert columns.upgrade(old) == {
        "acc_add_or_adds": 50.0, "auc_adds": 80.0, "auc_add_or_adds": 70.0,
        "auc_add_or_adds_icp": 75.0, "n": 2}  # fmt: skip
    assert columns.upgrade({"auc_adds": 1.0, "adds_auc": 2.0}) == {"auc_adds": 1.0}  # new wins
    assert columns.renamed("score_add_s") == "score_acc_add_or_adds"
    assert columns.renamed("miou") is None


def test_an_old_results_frame_upgrades_and_a_current_one_is_left_alone():
    old = pd.DataFrame({"cell_id": ["a"], "score_add_s": [1.0], "score_adds_auc": [2.0]})
    new = columns.upgrade_frame(old)
    assert list(new.columns) == ["cell_id", "score_acc_add_or_adds", "score_auc_adds"]
    assert columns.upgrade_frame(new) is new
    both = pd.DataFrame({"score_add_s": [1.0], "score_acc_add_or_adds": [3.0]})
    assert columns.upgrade_frame(both).to_dict("list") == {"score_acc_add_or_adds": [3.0]}
