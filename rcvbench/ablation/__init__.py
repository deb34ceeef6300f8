"""Ablation matrices: a TOML file -> cells -> trained and evaluated runs -> one results table.

A matrix file (``ablations/*.toml``) names the dataset, the preset, base overrides, the axes
to vary, excluded combinations, the metrics and the paper tables it regenerates::

    name = "cascade_vs_parallel"            # default: the file's stem
    description = "..."
    dataset = "synthetic"                   # or a BOP root (LM-O, YCB-V)
    benchmark = "lmo"                       # lmo | ycbv: which paper columns ours sit beside
    preset = "medium"
    tables = ["e2evs2s_combined", "e2evs2s_occLINEMOD"]
    metrics = ["miou", "vcs", "score_acc_add_or_adds"]
    figures = ["per_object", "training_curves", "runtime"]
    record = false                          # a recording.rrd per cell (for snapshots)

    [base]                                  # config overrides, as in a config TOML
    data.objects = [1]

    [axes]                                  # dotted config key -> values
    "model.architecture" = ["parallel", "cascade"]
    "loss.name" = ["Ls", "Lr+Lbce"]
    "eval.icp" = [false, true]

    [[exclude]]                             # every key/value must match to exclude
    "model.architecture" = "cascade"
    "loss.name" = "Ls"

    [resources]                             # per training job (Ray: task resources)
    num_cpus = 1
    num_gpus = 0

Cells are the product of the axes minus the excludes, in file order. Every id comes from
the scopes the config's fields declare (``rcvbench.config.digest``): a cell's id digests
every scope (runtime fields such as the run name, device and threads are in none), with the
dataset named by its label, never by an absolute path, so ids are the same on every machine.

Reuse: cells whose configs differ only in what shapes no network (the ``eval`` and
``record`` scopes) share one training job, the group (:func:`group_id`: the networks' ids
and the objects); the network is trained once into ``train/<group>/`` and each cell is
evaluated from it. Across groups, a network that is the same in two groups
(:func:`rcvbench.runs.network_id`: a cascade's ED_S under L_eps vs L_r, another M or other
keypoints; its ED_M under another ED_S setting) is adopted, finished, from the group that
trained it instead of training it again (:func:`rcvbench.runs.adopt_network`); such a job
starts when the jobs training what it adopts end, whatever else is still running (a failed
trainer releases it too: it then trains its own).
Across matrices (``share``, on by default; ``rcvbench ablate --no-share`` turns it off): before
a group trains, every network of every object is adopted from a finished, equal network
(same :func:`rcvbench.runs.network_id`, same dataset) of another store under the same runs
root (``runs/*/train/*``), skipping stores whose driver is running. Adopted networks keep the
donor's history, hence its training and convergence seconds; ``trained.json`` says which were
adopted and from where (``adopted``: {obj: {network: "<matrix>/train/<group>"}}).

The run store, ``runs/<matrix>/``, and what the stores of one runs root share (synthetic
datasets, ``runs/datasets/<dataset id>/``, generated once; the sample cache, ``runs/samples/``)
are laid out in :mod:`rcvbench.store`. A cell counts as finished only when its ``done``
marker exists (written after its results), so an interrupted run resumes where it stopped:
finished cells are skipped, training resumes from its last checkpoint, and
``results.parquet`` is rebuilt from the done cells each time (no duplicate, no lost row).

Executors: ``local`` (a process pool of ``workers`` processes, one training job each, torch
threads = ``threads``; ``workers = 0`` runs in this process) and ``ray`` (one Ray task per
training job with the matrix's ``num_cpus``/``num_gpus``; ``address`` names a cluster, none
starts or joins a local Ray). Every process needs rcvbench installed and the run store on
a shared filesystem.

Modules, in the order a run goes through them: :mod:`~rcvbench.ablation.spec` (the matrix
file, its cells and their ids), :mod:`~rcvbench.ablation.prepare` (the store's manifest and
the cells' datasets), :mod:`~rcvbench.ablation.jobs` (training jobs, what each waits for, what a
worker does), :mod:`~rcvbench.ablation.training` (a group's training and ``trained.json``),
:mod:`~rcvbench.ablation.adoption` (networks copied from other groups and stores),
:mod:`~rcvbench.ablation.executors` (local pool, Ray), :mod:`~rcvbench.ablation.gathering`
(the results table) and :mod:`~rcvbench.ablation.driver` (:func:`run_matrix`).
"""

from rcvbench.ablation.driver import RunReport, eta_text, format_run, run_matrix
from rcvbench.ablation.executors import EXECUTORS
from rcvbench.ablation.gathering import VOLATILE_PREFIXES, gather
from rcvbench.ablation.jobs import Job, make_jobs, run_job
from rcvbench.ablation.prepare import check_objects_present, dataset_roots, prepare_store
from rcvbench.ablation.spec import (
    BENCHMARKS,
    FIGURES,
    METRICS,
    Cell,
    Matrix,
    cell_id,
    expand,
    group_id,
    load_matrix,
    parse_matrix,
    select_cells,
)
from rcvbench.store import Store, store_lock

__all__ = [
    "Matrix",
    "Cell",
    "Job",
    "Store",
    "RunReport",
    "load_matrix",
    "parse_matrix",
    "expand",
    "select_cells",
    "cell_id",
    "group_id",
    "store_lock",
    "prepare_store",
    "dataset_roots",
    "check_objects_present",
    "make_jobs",
    "run_job",
    "gather",
    "run_matrix",
    "format_run",
    "eta_text",
    "VOLATILE_PREFIXES",
    "EXECUTORS",
    "BENCHMARKS",
    "FIGURES",
    "METRICS",
]
