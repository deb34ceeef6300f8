"""rcvbench.paper against the paper's tables: spot values, marks, and cross-table consistency."""

import pytest

from rcvbench import paper
from rcvbench.backends import PAPER_PARAMS


def test_spot_values_match_the_paper():
    assert paper.OCC_LINEMOD.value("RCVPose3D+ICP", "mean") == 74.5
    assert paper.OCC_LINEMOD.value("RCVPose3D", "ape") == 63.0
    assert paper.OCC_LINEMOD.rows["RCVPose3D"]["ape"].text == "63"  # printed as in the paper
    assert paper.OCC_LINEMOD.value("PointVoteNet+ICP", "holepuncher") == 90.6
    assert paper.OCC_LINEMOD.value("DPOD", "ape") is None  # the paper's "-"
    assert paper.CONVERGENCE_PARAMS.value("pointnet2", "params_m") == 1.8
    assert paper.CONVERGENCE_PARAMS.value("dgcnn", "time_h") == 70
    assert paper.GEO_LOSS.value(("Lr+Lbce", 1e-4), "vcs") == 94
    assert paper.GEO_LOSS.value(("Leps+Lbce", 1e-3), "acc_add_or_adds") == 47.5
    assert paper.E2E_VS_S2S_COMBINED.value(("cascade", "Lr+Lbce"), "miou_test") == 91.7
    assert paper.E2E_VS_S2S_LMO.value(("parallel_6sa", "Lr+Lbce", True), "params_m") == 4.31
    assert paper.E2E_VS_S2S_LMO.value(("parallel_4sa", "Ls", False), "memory_gb") == 20.4
    assert paper.DESCRIPTORS_COMBINED.value(("subdivnet", True), "ycb_auc_add_or_adds") == 90.6
    assert paper.YCB.value((True, "auc_add_or_adds", "RCVPose3D"), "mean") == 96.0
    assert paper.YCB.value((False, "auc_adds", "PoseCNN"), "002_master_chef_can") == 83.9
    # the paper's source prints "97. 1": read as 97.1
    assert paper.YCB.value((True, "auc_adds", "PVN3D+ICP"), "035_power_drill") == 97.1
    assert paper.YCB_DESCRIPTORS.value((True, "auc_add_or_adds", "subdivnet"), "mean") == 90.6
    assert paper.RESULTS_MEAN.value(("PoseCNN", True), "ycb_auc_adds") == 93.0
    assert paper.RESULTS_MEAN.value(("PoseCNN", True), "lmo_acc_add_or_adds") is None


def test_marks_are_the_papers_bold_and_underline():
    assert paper.OCC_LINEMOD.mark("RCVPose3D+ICP", "mean") == "second"
    assert paper.OCC_LINEMOD.mark("PointVoteNet+ICP", "mean") == "best"
    assert paper.OCC_LINEMOD.mark("RCVPose3D", "mean") == ""
    assert paper.GEO_LOSS.mark(("Lr+Lbce", 1e-4), "vcs") == "best"
    assert paper.GEO_LOSS.mark(("Lr+Lbce", 1e-3), "vcs") == "second"
    assert paper.RESULTS_MEAN.mark(("RCVPose3D", True), "ycb_auc_add_or_adds") == "best"
    assert paper.RESULTS_MEAN.mark(("RCVPose3D", True), "lmo_acc_add_or_adds") == "second"


def test_shapes_and_object_sets():
    assert len(paper.LMO_OBJECTS) == 8 and paper.LMO_SYMMETRIC == {"eggbox", "glue"}
    assert len(paper.YCB_OBJECTS) == 21
    assert paper.YCB_SYMMETRIC == {
        "024_bowl",
        "036_wood_block",
        "051_large_clamp",
        "052_extra_large_clamp",
        "061_foam_brick",
    }
    assert len(paper.OCC_LINEMOD.rows) == 17 and len(paper.YCB.rows) == 24
    assert len(paper.YCB_DESCRIPTORS.rows) == 20  # no Point Transformer row in the paper
    for table in paper.TABLES.values():
        for row in table.rows.values():
            assert tuple(row) == table.columns


def test_parameter_counts_agree_with_the_backend_registry():
    for backend, count in PAPER_PARAMS.items():
        assert paper.CONVERGENCE_PARAMS.value(backend, "params_m") == pytest.approx(count / 1e6)


def test_rcvpose3d_is_the_same_across_tables():
    lmo = paper.OCC_LINEMOD
    for icp, method in ((False, "RCVPose3D"), (True, "RCVPose3D+ICP")):
        mean = lmo.value(method, "mean")
        assert paper.RESULTS_MEAN.value(("RCVPose3D", icp), "lmo_acc_add_or_adds") == mean
        assert paper.E2E_VS_S2S_LMO.value(("cascade", "Lr+Lbce", icp), "acc_add_or_adds") == mean
        assert paper.DESCRIPTORS_COMBINED.value(("pointnet2", icp), "lmo_acc_add_or_adds") == mean
        per_object = [lmo.value(method, o) for o in paper.LMO_OBJECTS]
        assert sum(per_object) / 8 == pytest.approx(mean, abs=0.051)
        assert per_object == [
            paper.OCC_LINEMOD_DESCRIPTORS.value(("pointnet2", icp), o) for o in paper.LMO_OBJECTS
        ]
        pairs = (("auc_adds", "ycb_auc_adds"), ("auc_add_or_adds", "ycb_auc_add_or_adds"))
        for metric, column in pairs:
            ycb = [paper.YCB.value((icp, metric, "RCVPose3D"), o) for o in paper.YCB_COLUMNS]
            assert ycb == [
                paper.YCB_DESCRIPTORS.value((icp, metric, "pointnet2"), o)
                for o in paper.YCB_COLUMNS
            ]
            assert paper.RESULTS_MEAN.value(("RCVPose3D", icp), column) == ycb[-1]


def test_descriptor_means_agree_between_tables():
    for (backend, icp), row in paper.DESCRIPTORS_COMBINED.rows.items():
        lmo_mean = paper.OCC_LINEMOD_DESCRIPTORS.value((backend, icp), "mean")
        assert row["lmo_acc_add_or_adds"].value == lmo_mean
        if backend == "point_transformer":
            continue
        for metric in ("auc_adds", "auc_add_or_adds"):
            ycb_mean = paper.YCB_DESCRIPTORS.value((icp, metric, backend), "mean")
            assert row[f"ycb_{metric}"].value == ycb_mean


def test_parse_row_checks_the_column_count():
    row = paper.parse_row("*1.5 _2 -", ("a", "b", "c"))
    assert row["a"] == paper.Value(1.5, "1.5", "best")
    assert row["b"].mark == "second" and row["c"].value is None
    with pytest.raises(ValueError, match="expected 2"):
        paper.parse_row("1 2 3", ("a", "b"))


def test_table_lookup_names_the_choices():
    assert paper.table("YCB") is paper.YCB
    with pytest.raises(KeyError, match="geoLoss"):
        paper.table("nope")
