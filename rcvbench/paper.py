"""The paper's published numbers, as data (shared/paper/rcvpose3d.tex, every ``tabs/`` table).

Each table is a :class:`PaperTable`: ``rows[row_key][column] -> Value`` where a Value keeps
the number, the text the paper prints (``"63"``, ``"96.0"``) and the paper's mark (``"best"``
for bold, ``"second"`` for underline). ``None`` is the paper's ``-`` (not reported).

Rows are written below the way the paper prints them, one string per row: numbers in column
order, ``*x`` bold (best), ``_x`` underlined (second best), ``-`` not reported.

Object names: LM-O's eight objects (:data:`LMO_OBJECTS`, BOP ids :data:`LMO_OBJ_IDS`) and
YCB-V's 21 (:data:`YCB_OBJECTS`, BOP ids 1..21); symmetric objects (evaluated with ADD-S in
ADD(S)) are in :data:`LMO_SYMMETRIC` and :data:`YCB_SYMMETRIC` (the paper's ``*``).

Row keys use our config names where a row is one of our variants: backends by registry name
(``pointnet2``, ``point_transformer``, ``lppf`` = PPF+knn, ``lfpfh`` = FPFH+knn, ``dgcnn``,
``subdivnet``), losses by ``loss.name`` (``Ls``, ``Lr+Lbce``, ``Leps+Lbce``), ICP / refine as
bools. Typos in the paper's source are read as meant: YCB PVN3D+ICP "97. 1" is 97.1.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

LMO_OBJECTS = ("ape", "can", "cat", "driller", "duck", "eggbox", "glue", "holepuncher")
LMO_OBJ_IDS = {
    "ape": 1,
    "can": 5,
    "cat": 6,
    "driller": 8,
    "duck": 9,
    "eggbox": 10,
    "glue": 11,
    "holepuncher": 12,
}
LMO_SYMMETRIC = frozenset({"eggbox", "glue"})

YCB_OBJECTS = (
    "002_master_chef_can",
    "003_cracker_box",
    "004_sugar_box",
    "005_tomato_soup_can",
    "006_mustard_bottle",
    "007_tuna_fish_can",
    "008_pudding_box",
    "009_gelatin_box",
    "010_potted_meat_can",
    "011_banana",
    "019_pitcher_base",
    "021_bleach_cleanser",
    "024_bowl",
    "025_mug",
    "035_power_drill",
    "036_wood_block",
    "037_scissors",
    "040_large_marker",
    "051_large_clamp",
    "052_extra_large_clamp",
    "061_foam_brick",
)
YCB_OBJ_IDS = {name: i + 1 for i, name in enumerate(YCB_OBJECTS)}  # BOP YCB-V ids
YCB_SYMMETRIC = frozenset(
    {"024_bowl", "036_wood_block", "051_large_clamp", "052_extra_large_clamp", "061_foam_brick"}
)

BACKEND_NAMES = {
    "pointnet2": "PointNet++",
    "point_transformer": "Point Transformer",
    "lppf": "PPF+knn",
    "lfpfh": "FPFH+knn",
    "dgcnn": "DGCNN",
    "subdivnet": "SubdivNet",
}
LOSS_NAMES = {"Ls": "L_s", "Lr+Lbce": "L_r + L_bce", "Leps+Lbce": "L_eps + L_bce"}

MARKS = {"*": "best", "_": "second"}


@dataclass(frozen=True)
class Value:
    """One published number: ``value`` (None for ``-``), ``text`` as printed, ``mark``."""

    value: float | None
    text: str
    mark: str = ""  # "best" (bold) | "second" (underline) | ""


@dataclass(frozen=True)
class PaperTable:
    """A paper table: ``rows[row_key][column] -> Value`` in the paper's row order."""

    name: str  # the file under tabs/ (without .tex)
    label: str  # the LaTeX label
    caption: str
    columns: tuple[str, ...]
    rows: dict[Any, dict[str, Value]] = field(default_factory=dict)

    def value(self, row: Any, column: str) -> float | None:
        return self.rows[row][column].value

    def mark(self, row: Any, column: str) -> str:
        return self.rows[row][column].mark


def parse_row(text: str, columns: tuple[str, ...]) -> dict[str, Value]:
    """``"63 *96.4 _58.5 -"`` -> {column: Value}; the count must match ``columns``."""
    tokens = text.split()
    if len(tokens) != len(columns):
        raise ValueError(f"row {text!r} has {len(tokens)} values, expected {len(columns)}")
    out = {}
    for col, tok in zip(columns, tokens):
        mark = MARKS.get(tok[0], "")
        tok = tok[1:] if mark else tok
        out[col] = Value(None, "-", mark) if tok == "-" else Value(float(tok), tok, mark)
    return out


def _table(
    name: str, label: str, caption: str, columns: tuple[str, ...], rows: dict[Any, str]
) -> PaperTable:
    return PaperTable(
        name, label, caption, columns, {key: parse_row(text, columns) for key, text in rows.items()}
    )


# --- tabs/results_mean-rev2: LMO and YCB averages ---------------------------------------------

# Row key (method, refine). Columns: YCB ADD(S) AUC, YCB ADD-S AUC, LMO ADD(S) [%].
RESULTS_MEAN_MODES = {
    "RGB": (
        "Oberweger",
        "Hu et al.",
        "Pix2Pose",
        "DPOD",
        "PVNet",
        "PPRN",
        "SSD6D",
        "PoseCNN",
        "GDR-Net",
        "SO-Pose",
    ),
    "RGB-D/RGB+3D": ("Tian et al.", "RCVPose", "PVN3D", "FFB6D", "PointVoteNet"),
    "3D/Mesh": ("BaseNet", "RCVPose3D"),
}
RESULTS_MEAN = _table(
    "results_mean-rev2",
    "tab:resultscombined",
    "LMO and YCB average accuracy results.",
    ("ycb_auc_add_or_adds", "ycb_auc_adds", "lmo_acc_add_or_adds"),
    {
        ("Oberweger", False): "72.8 - 27.1",
        ("Hu et al.", False): "- - 30.4",
        ("Pix2Pose", False): "- - 32.0",
        ("DPOD", False): "- - 32.8",
        ("DPOD", True): "- - 47.3",
        ("PVNet", False): "73.4 - 40.8",
        ("PPRN", False): "83.1 - 58.4",
        ("SSD6D", True): "- - 27.5",
        ("PoseCNN", False): "59.9 75.8 24.9",
        ("PoseCNN", True): "85.4 93.0 -",
        ("GDR-Net", True): "84.4 91.6 62.2",
        ("SO-Pose", True): "83.9 90.9 62.3",
        ("Tian et al.", False): "- 91.8 -",
        ("RCVPose", False): "95.2 96.6 70.2",
        ("RCVPose", True): "_95.9 *97.2 71.1",
        ("PVN3D", False): "91.8 95.5 63.2",
        ("PVN3D", True): "92.3 96.1 -",
        ("FFB6D", False): "92.7 _96.6 66.2",
        ("PointVoteNet", True): "- - *75.1",
        ("BaseNet", False): "- 91.4 -",
        ("BaseNet", True): "- 94.7 -",
        ("RCVPose3D", False): "95.7 96.3 73.7",
        ("RCVPose3D", True): "*96.0 _96.6 _74.5",
    },
)

# --- tabs/e2evs2s_combined: segmentation and regression, parallel vs cascade (LMO) -----------

E2E_VS_S2S_COMBINED = _table(
    "e2evs2s_combined",
    "tab:e2evs2scombined",
    "Performance of segmentation for parallel vs. cascade architectures and varying losses, on LMO",
    ("miou_train", "miou_test", "vcs_train", "vcs_test"),
    {
        ("parallel", "Ls"): "85.6 63.2 54.5 52.1",
        ("parallel", "Lr+Lbce"): "91.2 _76.3 63.5 _61.7",
        ("cascade", "Lr+Lbce"): "100 *91.7 95.4 *93.7",  # printed "L_r, L_bce": two networks
    },
)

# --- tabs/e2evs2s_occLINEMOD: pose accuracy, memory, capacity, fps (LMO) ---------------------

# Row key (architecture, loss, icp); architecture parallel_4sa | parallel_6sa | cascade.
# memory (GB), capacity (M parameters) and fps are shared by each architecture's rows.
E2E_VS_S2S_LMO = _table(
    "e2evs2s_occLINEMOD",
    "tab:e2evs2s",
    "Pose estimation accuracy (ADD(s)) for parallel vs. cascade architectures and varying "
    "losses, on LMO",
    ("acc_add_or_adds", "memory_gb", "params_m", "fps"),
    {
        ("parallel_4sa", "Ls", False): "49.9 20.4 1.88 16",
        ("parallel_4sa", "Ls", True): "50.3 20.4 1.88 16",
        ("parallel_4sa", "Lr+Lbce", False): "61.5 20.4 1.88 16",
        ("parallel_4sa", "Lr+Lbce", True): "61.9 20.4 1.88 16",
        ("parallel_6sa", "Lr+Lbce", False): "63.2 25.7 4.31 15",
        ("parallel_6sa", "Lr+Lbce", True): "63.7 25.7 4.31 15",
        ("cascade", "Lr+Lbce", False): "_73.7 25.1 3.76 15",
        ("cascade", "Lr+Lbce", True): "*74.5 25.1 3.76 15",
    },
)

# --- tabs/desciptors_combined: six backends, ICP off/on ----------------------------------------

# Row key (backend, icp). Columns: LMO ADD(S), YCB ADD-S AUC, YCB ADD(S) AUC.
DESCRIPTORS_COMBINED = _table(
    "desciptors_combined",
    "tab:descriptors_combined",
    "Average accuracies of varied 3D descriptors",
    ("lmo_acc_add_or_adds", "ycb_auc_adds", "ycb_auc_add_or_adds"),
    {
        ("pointnet2", False): "73.7 96.3 95.7",
        ("pointnet2", True): "*74.5 *96.6 *96.0",
        ("point_transformer", False): "73.3 95.7 95.3",
        ("point_transformer", True): "_73.8 _96.0 _95.6",
        ("lppf", False): "70.8 95.5 95.0",
        ("lppf", True): "71.7 95.8 95.2",
        ("lfpfh", False): "70.6 94.6 93.2",
        ("lfpfh", True): "71.3 94.9 93.6",
        ("dgcnn", False): "70.1 92.8 90.9",
        ("dgcnn", True): "70.7 93.0 91.1",
        ("subdivnet", False): "65.4 92.0 90.4",
        ("subdivnet", True): "66.2 92.2 90.6",
    },
)

# --- tabs/geoLoss: radial pair loss L_P vs L_eps, two learning rates ---------------------------

# Row key (loss, initial lr). The paper prints the transpose (metrics as rows).
# convergence_h in hours, vcs in %, acc_add_or_adds (ADD(S)) in %.
GEO_LOSS = _table(
    "geoLoss",
    "tab:geoloss",
    "Impact of Radial Pair Loss L_P on radii regression",
    ("convergence_h", "vcs", "acc_add_or_adds"),
    {
        ("Leps+Lbce", 1e-3): "5 45 47.5",
        ("Leps+Lbce", 1e-4): "8 87 68.2",
        ("Lr+Lbce", 1e-3): "*3 _90 _73.2",
        ("Lr+Lbce", 1e-4): "_4 *94 *74.5",
    },
)

# --- tabs/convergenceTrainableParam: training time and parameters per backend ---------------

CONVERGENCE_PARAMS = _table(
    "convergenceTrainableParam",
    "tab:convergenceAndTParam",
    "Training time and number of trainable parameters comparison of different 3D feature "
    "descriptors",
    ("time_h", "params_m"),
    {
        "pointnet2": "*16 *1.8",
        "point_transformer": "22 4.7",
        "lppf": "48 9.7",
        "lfpfh": "48 9.8",
        "dgcnn": "70 10.2",
        "subdivnet": "65 5.8",
    },
)

# --- tabs/occLINEMOD-rev2: LMO per object -------------------------------------------------------

LMO_COLUMNS = (*LMO_OBJECTS, "mean")
OCC_LINEMOD_MODES = {
    "RGB": ("Oberweger", "Hu et al.", "Pix2Pose", "DPOD", "PVNet", "PPRN"),
    "RGB+D ref": ("YOLO6D", "SSD6D+ref", "PoseCNN", "DPOD+ref"),
    "RGB-D/RGB+3D": ("RCVPose", "RCVPose+ICP", "PVN3D", "FFB6D", "PointVoteNet+ICP"),
    "3D/Mesh": ("RCVPose3D", "RCVPose3D+ICP"),
}
OCC_LINEMOD = _table(
    "occLINEMOD-rev2",
    "tab:OccLinemod",
    "LMO accuracy results (ADD for non-symmetric, ADD-S for symmetric objects *)",
    LMO_COLUMNS,
    {
        "Oberweger": "12.1 39.9 8.2 45.2 17.2 22.1 35.8 36.0 27.1",
        "Hu et al.": "17.6 53.9 3.3 62.4 19.2 25.9 39.6 21.3 30.4",
        "Pix2Pose": "22.0 44.7 22.7 44.7 15.0 25.2 32.4 49.5 32.0",
        "DPOD": "- - - - - - - - 32.8",
        "PVNet": "15.8 63.3 16.7 25.2 65.7 50.2 49.6 39.7 40.8",
        "PPRN": "- - - - - - - - 58.4",
        "YOLO6D": "- - - - - - - - 6.4",
        "SSD6D+ref": "- - - - - - - - 27.5",
        "PoseCNN": "9.6 45.2 0.9 41.4 19.6 22.0 38.5 22.1 24.9",
        "DPOD+ref": "- - - - - - - - 47.3",
        "RCVPose": "60.3 92.5 50.2 78.2 52.1 81.2 72.1 75.2 70.2",
        "RCVPose+ICP": "61.3 93 51.2 78.8 53.4 *82.3 _72.9 75.8 71.1",
        "PVN3D": "33.9 88.6 39.1 78.4 41.9 80.9 68.1 74.7 63.2",
        "FFB6D": "- - - - - - - - 66.2",
        "PointVoteNet+ICP": "*70.0 _95.5 *60.8 *87.9 *70.7 58.7 66.9 *90.6 *75.1",
        "RCVPose3D": "63 96.1 57.3 81.4 54.2 81.5 75.1 80.7 73.7",
        "RCVPose3D+ICP": "_65.7 *96.4 _58.5 _81.7 _54.7 _82 *75.4 _81.2 _74.5",
    },
)

# --- tabs/occlinemod_descriptors-rev2: LMO per object per backend ------------------------------

# Row key (backend, icp).
OCC_LINEMOD_DESCRIPTORS = _table(
    "occlinemod_descriptors-rev2",
    "tab:OccLinemodDescriptors",
    "LMO accuracy results for different descriptors",
    LMO_COLUMNS,
    {
        ("pointnet2", False): "63 96.1 57.3 81.4 54.2 81.5 75.1 80.7 73.7",
        ("pointnet2", True): "*65.7 *96.4 *58.5 *81.7 _54.7 *82 *75.4 81.2 *74.5",
        ("point_transformer", False): "59.2 93.4 56.8 80.8 58.2 79.6 73.2 85.4 73.3",
        ("point_transformer", True): "_59.9 _93.7 _57.2 _81.1 *58.6 _80.1 73.6 _85.8 _73.8",
        ("lppf", False): "55.7 88.6 51.2 78.2 54.1 79.4 73.8 85.7 70.8",
        ("lppf", True): "56.8 89.4 51.6 78.8 54.8 80.2 _74.3 *87.2 71.7",
        ("lfpfh", False): "55.4 89.2 50.2 77.8 52.6 80.9 72.4 86.3 70.6",
        ("lfpfh", True): "55.7 90.2 50.8 78.2 53.8 81.4 73.2 *87.2 71.3",
        ("dgcnn", False): "58 87.2 53.4 77.8 51.9 78.7 71.2 82.3 70.1",
        ("dgcnn", True): "59.2 88.6 54.1 78.2 52.1 78.7 71.7 82.7 70.7",
        ("subdivnet", False): "42.3 83.2 49.2 77.8 48.7 77.9 69.2 75.2 65.4",
        ("subdivnet", True): "45.2 83.7 49.7 78.2 49.2 78.2 70.1 75.2 66.2",
    },
)

# --- tabs/YCB: YCB-V per object ------------------------------------------------------------------

# Row key (refine, metric, method); metric auc_adds (ADD-S AUC) | auc_add_or_adds (ADD(S) AUC).
# Under refine=True the rows "RCVPose3D" are RCVPose3D + ICP.
YCB_COLUMNS = (*YCB_OBJECTS, "mean")
# fmt: off
YCB = _table(
    "YCB",
    "tab:YCBVideoFull",
    "YCB accuracy results: ADD-S AUC and ADD(S) AUC",
    YCB_COLUMNS,
    {
        (False, "auc_adds", "PoseCNN"):
            "83.9 76.9 84.2 81.0 90.4 88.0 79.1 87.2 78.5 86.0 77.0 "
            "71.6 69.6 78.2 72.7 64.3 56.9 71.7 50.2 44.1 88.0 75.8",
        (False, "auc_adds", "BaseNet"):
            "95.4 93 98.5 96.5 97.7 97.7 97.3 *99 95.7 97.7 _97.9 "
            "97.4 *97.7 97.8 *97.7 *94.9 91.3 98 77.4 66.4 *98 94.4",
        (False, "auc_adds", "DF(per-pixel)"):
            "95.3 92.5 95.1 93.8 95.8 95.7 94.3 97.2 89.3 90.0 93.6 "
            "94.4 86.0 95.3 92.1 89.5 90.1 95.1 71.5 70.2 92.2 91.2",
        (False, "auc_adds", "PVN3D"):
            "_96.0 96.1 _97.4 96.2 97.5 96 _97.1 97.7 93.3 96.6 97.4 "
            "96.0 90.2 97.6 96.7 90.4 _96.7 *96.7 93.6 88.4 96.8 95.5",
        (False, "auc_adds", "FFB6D"):
            "*96.3 96.3 *97.6 95.6 _97.8 _96.8 _97.1 _98.1 94.7 97.2 97.6 "
            "96.8 _96.3 97.3 _97.2 92.6 *97.7 _96.6 *96.8 *96.0 *97.3 *96.6",
        (False, "auc_adds", "RCVPose"):
            "95.7 *97.2 *97.6 *98.2 *97.9 *98.2 *97.7 97.7 _97.9 _97.9 96.2 "
            "*99.2 95.2 _98.4 96.2 89.1 96.2 95.9 _95.2 _94.7 95.7 *96.6",
        (False, "auc_adds", "RCVPose3D"):
            "92.1 _96.9 _97.4 _96.9 97.6 96.7 *97.7 97.8 *98.7 *98.2 *98.4 "
            "_98.6 92.2 *98.6 97.1 _93.2 *97.7 *96.7 92 93.4 95 _96.3",
        (False, "auc_add_or_adds", "PoseCNN"):
            "50.2 53.1 68.4 66.2 81.0 70.7 62.7 75.2 59.5 72.3 53.3 "
            "50.3 69.6 58.5 55.3 64.3 35.8 58.3 50.2 44.1 88.0 59.9",
        (False, "auc_add_or_adds", "DF(per-pixel)"):
            "70.7 86.9 90.8 84.7 90.9 79.6 89.3 95.8 79.6 76.7 87.1 "
            "87.5 86.0 83.8 83.7 89.5 77.4 89.1 71.5 70.2 92.2 82.9",
        (False, "auc_add_or_adds", "PVN3D"):
            "80.5 94.8 96.3 88.5 96.2 89.3 95.7 96.1 88.6 93.7 96.5 "
            "93.2 90.2 95.4 95.1 90.4 92.7 91.8 93.6 88.4 _96.8 91.8",
        (False, "auc_add_or_adds", "FFB6D"):
            "80.6 94.6 96.6 89.6 _97 88.9 94.6 96.9 88.1 94.9 _96.9 "
            "94.8 _96.3 94.2 _95.9 _92.6 _95.7 89.1 *96.8 *96.0 *97.3 92.7",
        (False, "auc_add_or_adds", "BaseNet"):
            "46.9 76.7 *97.5 72.7 79.2 72 94.4 *98.6 _90.6 95.1 96.1 "
            "95.4 83.9 93.9 94.9 90 75.8 92.2 68.5 25.3 92.9 82.5",
        (False, "auc_add_or_adds", "RCVPose"):
            "*93.6 _95.7 _97.2 *94.7 *97.2 *96.4 *97.1 96.5 90.2 _96.7 95.7 "
            "_97.8 *95.2 _96.3 95.4 89.1 _94.7 _92.4 *95.2 94.7 95.7 _95.2",
        (False, "auc_add_or_adds", "RCVPose3D"):
            "_91.7 *96.2 95.4 _94.3 95.6 _96.2 _96.7 _97 *98.2 *97.9 *97.7 "
            "*98.2 92.2 *98.6 *96.7 *93.2 *97.2 *96.4 92 93.4 95 *95.7",
        (True, "auc_adds", "PoseCNN+ICP"):
            "_95.8 92.7 98.2 94.5 *98.6 _97.1 97.9 *98.8 92.7 97.1 _97.8 "
            "96.9 81.0 94.9 *98.2 87.6 91.7 97.2 75.2 64.4 _97.2 93.0",
        (True, "auc_adds", "DF(iterative)"):
            "96.4 95.8 97.6 94.5 97.3 _97.1 96.0 98.0 90.7 96.2 97.5 "
            "95.9 89.5 96.7 96.0 _92.8 92.0 _97.6 72.5 69.9 92.0 93.2",
        (True, "auc_adds", "PVN3D+ICP"):
            "95.2 94.4 *97.9 95.9 _98.3 96.7 *98.2 *98.8 93.8 98.2 97.6 "
            "97.2 _92.8 97.7 97.1 91.1 95.0 *98.1 _95.6 90.5 *98.2 96.1",
        (True, "auc_adds", "RCVPose+ICP"):
            "*96.2 *97.9 *97.9 *99 98.2 *98.6 _98.1 _98.4 _98.4 _98.3 97.2 "
            "*99.6 *96.9 *98.7 96.4 90.7 _96.4 96.6 *96.2 *95.1 96.6 *97.2",
        (True, "auc_adds", "RCVPose3D"):
            "92.4 _97.2 _97.7 _97.2 97.9 97 98 98 *99 *98.5 *98.7 "
            "_98.8 92.4 _98.6 _97.4 *93.7 *97.9 97 92.3 _93.7 95.2 _96.6",
        (True, "auc_add_or_adds", "PoseCNN+ICP"):
            "68.1 83.4 97.1 81.8 98.0 83.9 96.6 _98.1 83.5 91.9 _96.9 "
            "92.5 81.0 81.1 97.7 87.6 78.4 85.3 75.2 64.4 _97.2 85.4",
        (True, "auc_add_or_adds", "DF(iterative)"):
            "73.2 94.1 96.5 85.5 94.7 81.9 93.3 96.7 83.6 83.3 _96.9 "
            "89.9 89.5 88.9 92.7 _92.8 77.9 93.0 72.5 69.9 92.0 86.1",
        (True, "auc_add_or_adds", "PVN3D+ICP"):
            "79.3 91.5 _96.9 89.0 *97.9 90.7 _97.1 *98.3 87.9 96.0 _96.9 "
            "_95.9 _92.8 96.0 95.7 91.1 87.2 91.6 _95.6 90.5 *98.2 92.3",
        (True, "auc_add_or_adds", "RCVPose+ICP"):
            "*94.7 _96.4 *97.6 *95.4 _97.7 *96.7 *97.4 97.9 _92.6 _97.2 96.7 "
            "*98.4 *95.3 _97.1 _96.9 90.7 _94.9 _93.2 *96.2 *95.1 96.6 _95.9",
        (True, "auc_add_or_adds", "RCVPose3D"):
            "_92 *96.8 95.6 _94.6 95.9 _96.4 97 97.3 *98.4 *98.2 *98 "
            "*98.4 92.5 *98.8 *97 *93.7 *97.2 *96.7 92.3 _93.7 95.2 *96.0",
    },
)
# fmt: on

# --- tabs/ycb_descriptors: YCB-V per object per backend (no Point Transformer row) -----------

# Row key (refine, metric, backend).
# fmt: off
YCB_DESCRIPTORS = _table(
    "ycb_descriptors",
    "tab:YCBVideoDescriptors",
    "YCB ADD-S AUC and ADD(S) AUC results with different descriptors",
    YCB_COLUMNS,
    {
        (False, "auc_adds", "pointnet2"):
            "_92.1 *96.9 _97.4 *96.9 _97.6 *96.7 *97.7 *97.8 *98.7 *98.2 *98.4 "
            "*98.6 *92.2 *98.6 *97.1 _93.2 *97.7 _96.7 _92 *93.4 *95 *96.3",
        (False, "auc_adds", "lppf"):
            "*92.3 _96.2 *97.6 93.2 *97.7 93.2 _97.6 96.9 _97.9 _97.4 _97.7 "
            "_98.2 *92.2 _97.7 _96.9 _93.2 _96.7 _93.2 *92.3 _93.2 _94.7 _95.5",
        (False, "auc_adds", "lfpfh"):
            "90.2 95.6 95.1 91.7 94.9 94.3 95.7 _97.2 96.2 97.1 96.2 "
            "97.7 87.9 97.3 96.1 *93.5 96 *96.9 91.2 92.2 93.4 94.6",
        (False, "auc_adds", "dgcnn"):
            "87.2 94.7 95.2 _93.7 90.4 _94.5 93.2 96.7 93.2 96 95.1 "
            "93.2 84.3 94.2 95.4 91.2 95.1 94.2 89.6 90.9 91.1 92.8",
        (False, "auc_adds", "subdivnet"):
            "89.1 92.6 93.3 90.2 91.2 92.1 94.1 95.9 93.6 96.3 92.4 "
            "91.7 83.8 94.4 93.7 91.4 93.4 91.7 90 88.7 91.4 92.0",
        (False, "auc_add_or_adds", "pointnet2"):
            "*91.7 *96.2 *95.4 *94.3 *95.6 *96.2 *96.7 *97 *98.2 *97.9 *97.7 "
            "*98.2 *92.2 *98.6 *96.7 _93.2 *97.2 *96.4 _92 *93.4 *95 *95.7",
        (False, "auc_add_or_adds", "lppf"):
            "*91.7 _95.9 _93.4 _92.8 _94.3 _95.1 _95.3 95.4 _97.1 _96.4 _96.2 "
            "_97.4 *92.2 *98.6 _96.1 _93.2 _97 _95.7 *92.3 _93.2 _94.7 _95.0",
        (False, "auc_add_or_adds", "lfpfh"):
            "88.7 94.8 _93.7 89.6 93.2 92.3 94.3 _95.6 94.4 95.1 93.6 "
            "96.1 _87.9 _95.7 93.1 *93.5 94.3 95.2 91.2 92.2 93.4 93.2",
        (False, "auc_add_or_adds", "dgcnn"):
            "86.9 93.2 91.7 90.2 88.6 94.2 91.7 93.3 90.1 94.2 91.5 "
            "90.7 80.2 92.7 92.6 88.7 92.3 93.7 89.6 90.9 91.1 90.9",
        (False, "auc_add_or_adds", "subdivnet"):
            "_88.8 91.4 90 89.4 90.2 91.3 92.4 94.1 91.2 93.9 91.1 "
            "88.6 80 93.1 91.5 89.2 91.7 90.9 90 88.7 91.4 90.4",
        (True, "auc_adds", "pointnet2"):
            "_92.4 *97.2 _97.7 *97.2 _97.9 *97 *98 *98 *99 *98.5 *98.7 "
            "*98.8 *92.4 *98.6 *97.4 *93.7 *97.9 _97 _92.3 _93.7 *95.2 *96.6",
        (True, "auc_adds", "lppf"):
            "*92.6 _96.4 *98.2 _93.9 *98 93.9 _97.9 97.1 _98.2 _97.6 _97.9 "
            "_98.6 *92.4 _97.9 _97.2 93.5 _97 93.4 *92.6 _93.5 _95 _95.8",
        (True, "auc_adds", "lfpfh"):
            "90.5 96 95.6 92 95.2 _94.7 95.9 _97.4 96.5 97.3 96.5 "
            "97.9 _87.9 97.5 96.4 *93.9 96.4 *97.1 91.4 _93.5 93.7 94.9",
        (True, "auc_adds", "dgcnn"):
            "87.5 95 95.4 94 90.6 _94.7 93.5 96.9 93.4 96.3 95.4 "
            "93.5 84.3 94.4 95.7 91.2 95.3 94.4 89.8 91.1 91.3 93.0",
        (True, "auc_adds", "subdivnet"):
            "89.3 92.9 93.5 90.4 91.5 92.4 94.4 96.1 93.9 96.5 92.6 "
            "92 83.8 94.7 94 91.4 93.6 92 90.2 89 91.6 92.2",
        (True, "auc_add_or_adds", "pointnet2"):
            "*92 *96.8 *95.6 *94.6 *95.9 *96.4 *97 *97.3 *98.4 *98.2 *98 "
            "*98.4 *92.5 _98.8 *97 *93.7 *97.2 *96.7 _92.3 *93.7 *95.2 *96.0",
        (True, "auc_add_or_adds", "lppf"):
            "*92 _96.2 93.7 _93.1 _94.5 _95.4 _95.9 95.6 _97.3 _96.6 _96.4 "
            "_97.6 _92.4 *98.9 _96.4 _93.5 _97.1 _96 *92.6 93.5 _95 _95.2",
        (True, "auc_add_or_adds", "lfpfh"):
            "_89 95.3 _94.1 90.1 _93.5 92.6 94.7 _95.9 94.7 95.9 93.8 "
            "96.4 87.9 96.1 93.3 _93.9 95 95.5 91.4 93.5 93.7 93.6",
        (True, "auc_add_or_adds", "dgcnn"):
            "87.2 93.4 92 90.4 88.9 94.5 92 93.5 90.4 94.4 91.8 "
            "90.9 80.2 92.7 92.9 88.7 92.5 94 89.8 91.1 91.3 91.1",
        (True, "auc_add_or_adds", "subdivnet"):
            "89.1 91.6 90.2 89.7 90.4 91.6 92.6 94.4 91.5 94.2 91.4 "
            "88.8 80 93.3 91.8 89.2 91.9 91.1 90.2 89 91.6 90.6",
    },
)
# fmt: on

# --- figs/fig-NoofVotes: the number of votes M -------------------------------------------------


@dataclass(frozen=True)
class VotesFigure:
    """Fig. NoofVotes. The paper publishes the curve only as an image (not in the source):
    what the text states is kept here, the curve's values are not available."""

    label: str = "fig:NoofVotes"
    object: str = "ape"  # tested on ape in LMO
    m_values: tuple[int, ...] = (2**7, 2**8, 2**9, 2**10, 2**11)
    best_m: int = 2**10
    metrics: tuple[str, ...] = ("vcs_train", "vcs_test", "acc_add_or_adds")
    note: str = (
        "batch 8 -> 4 at M = 2^11 (GPU memory); training VCS consistently high, both "
        "VCS and ADD(S) drop slightly above 2^10"
    )


NUM_VOTES = VotesFigure()

TABLES: dict[str, PaperTable] = {
    "results_mean": RESULTS_MEAN,
    "e2evs2s_combined": E2E_VS_S2S_COMBINED,
    "e2evs2s_occLINEMOD": E2E_VS_S2S_LMO,
    "descriptors_combined": DESCRIPTORS_COMBINED,
    "geoLoss": GEO_LOSS,
    "convergenceTrainableParam": CONVERGENCE_PARAMS,
    "occLINEMOD": OCC_LINEMOD,
    "occlinemod_descriptors": OCC_LINEMOD_DESCRIPTORS,
    "YCB": YCB,
    "ycb_descriptors": YCB_DESCRIPTORS,
}


def table(name: str) -> PaperTable:
    """The paper table ``name`` (a key of :data:`TABLES`); KeyError lists the names."""
    if name not in TABLES:
        raise KeyError(f"no paper table {name!r} (expected one of {', '.join(TABLES)})")
    return TABLES[name]


__all__ = [
    "Value",
    "PaperTable",
    "VotesFigure",
    "TABLES",
    "NUM_VOTES",
    "table",
    "parse_row",
    "LMO_OBJECTS",
    "LMO_OBJ_IDS",
    "LMO_SYMMETRIC",
    "YCB_OBJECTS",
    "YCB_OBJ_IDS",
    "YCB_SYMMETRIC",
    "BACKEND_NAMES",
    "LOSS_NAMES",
    "LMO_COLUMNS",
    "YCB_COLUMNS",
    "RESULTS_MEAN",
    "E2E_VS_S2S_COMBINED",
    "E2E_VS_S2S_LMO",
    "DESCRIPTORS_COMBINED",
    "GEO_LOSS",
    "CONVERGENCE_PARAMS",
    "OCC_LINEMOD",
    "OCC_LINEMOD_DESCRIPTORS",
    "YCB",
    "YCB_DESCRIPTORS",
]
