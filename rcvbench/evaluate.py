"""The inference pipeline over a test split: one result row per (frame, object).

For every annotated instance of a target object in the split::

    ED_S segment -> sample <= M voters -> ED_M regress radii      (models.predict)
      -> radial voting per keypoint                                 (voting.vote)
      -> Horn fit of model keypoints onto voted keypoints           (pose.fit_rigid)
      -> optional ICP of the model onto the predicted foreground    (pose.icp)
      -> ADD, ADD-S, ADD(S), keypoint errors, VCS, mIoU             (metrics)

Each stage is timed. A frame whose prediction is empty (no point above the threshold, or
voting/fitting refused the voters) gives a row marked ``failed`` with infinite errors,
which count as incorrect and add no AUC area; the run goes on.

``oracle=True`` skips the networks: the GT foreground and GT radii go straight into voting
and the fit. On noise-free synthetic frames it scores ADD(S) ~ 1.0, which proves the chain
from voting to metrics.

Outputs in the run directory: ``results.parquet`` (the rows: their columns are
:data:`rcvbench.columns.FRAME_COLUMNS`), ``summary.json`` (per object and mean:
:data:`rcvbench.columns.SUMMARY_COLUMNS`), ``bop_results.csv`` (BOP challenge format). All
written atomically.
"""

from __future__ import annotations

import heapq
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from rcvbench import columns as C
from rcvbench import export, metrics, pose, runs, voting
from rcvbench.atomic import atomic_write_bytes, atomic_write_text
from rcvbench.config import SCOPES, Config, digest
from rcvbench.data.open import sample_source
from rcvbench.errors import InputError
from rcvbench.progress import progress_bar

if TYPE_CHECKING:
    from rcvbench.recording import FrameDetail
    from rcvbench.recording.protocol import RunRecorder

STAGES = C.STAGES


@dataclass
class FrameResult:
    """What one (frame, object) produced: the row plus arrays kept for recording."""

    row: dict[str, Any]
    detail: dict[str, Any] = field(default_factory=dict)


def _np(x: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _failed_row_metrics(icp: bool) -> dict[str, float]:
    """Errors of a frame without a pose: infinite (incorrect, no AUC area); with ICP off
    the ICP columns are NaN (not evaluated)."""
    inf, icp_err = math.inf, (math.inf if icp else math.nan)
    return {
        **dict.fromkeys(C.POSE_ERRORS, inf),
        **{k + C.ICP: icp_err for k in C.POSE_ERRORS},
        C.KP_ERR_MM: math.nan,
    }


def vote_keypoints(
    voters: torch.Tensor,
    radii: torch.Tensor,
    valid: torch.Tensor,
    cfg: Config,
) -> voting.VoteResult:
    """Radial voting of K keypoints from (M, 3) voters and (M, K) radii (cfg.voting).

    Raises InputError when there are fewer than 3 voters or a keypoint got no vote.
    """
    n = int(valid.sum())
    if n < 3:
        raise InputError(f"only {n} voters above the segmentation threshold")
    result = voting.vote(
        voters,
        radii,
        cfg.voting.rho,
        shell=cfg.voting.shell,
        valid=valid,
        margin_voxels=cfg.voting.margin_voxels,
        voxel_budget=cfg.voting.voxel_budget,
    )
    if not np.isfinite(_np(result.keypoints)).all():
        raise InputError("a keypoint received no vote")
    return result


def refine_icp(
    obj: Any, scene: np.ndarray, R: np.ndarray, t: np.ndarray, cfg: Config
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """ICP of the model onto the predicted foreground (cfg.eval); (R, t, fitness, rmse) of
    the last stage: one at icp_max_corr_rel, or first one at icp_coarse_rel when that is
    set. icp_robust_rel weighs the last stage's residuals only: the coarse stage keeps least
    squares and its wide basin. The model cloud is obj.surface(icp_model_points). Fewer
    than 3 scene points leave the pose as it is."""
    if len(scene) < 3:
        return R, t, 0.0, 0.0
    coarse = [(cfg.eval.icp_coarse_rel, 0.0)] if cfg.eval.icp_coarse_rel > 0 else []
    fine = (cfg.eval.icp_max_corr_rel, cfg.eval.icp_robust_rel)
    points, normals = obj.surface(cfg.eval.icp_model_points)
    for max_corr_rel, robust_rel in [*coarse, fine]:
        icp = pose.icp(
            points,
            scene,
            R,
            t,
            obj.diameter,
            mode=cfg.eval.icp_mode,
            max_corr_rel=max_corr_rel,
            iterations=cfg.eval.icp_iterations,
            src_normals=normals,
            robust_rel=robust_rel,
        )
        R, t = _np(icp.R), _np(icp.t)
    return R, t, float(icp.fitness), float(icp.rmse)


def _predict(
    sample, model, generator, oracle, timings, oracle_noise=0.0, gate_radius=0.0, min_points=0
):
    """Voters (M, 3), radii (M, K), validity (M,), probabilities (N,) and the foreground
    (N,) bool the voters came from, of one sample: the networks' (at least ``min_points``
    of it, :func:`rcvbench.models.at_least`, gated at ``gate_radius`` metres,
    :func:`rcvbench.models.gate_foreground`), or the GT ones in
    oracle mode (radii + N(0, oracle_noise^2) metres, clamped at 0, drawn from a generator
    of the frame's ids)."""
    if oracle:
        probs = (_np(sample["labels"]) > 0.5).astype(np.float32)
        radii = torch.as_tensor(sample["radii"], dtype=torch.float32)
        if oracle_noise > 0:
            ids = [int(sample[k]) for k in ("scene_id", "im_id", "obj_id")]
            noise = np.random.default_rng([*ids, 17]).normal(0.0, oracle_noise, radii.shape)
            radii = (radii + torch.as_tensor(noise, dtype=torch.float32)).clamp_min(0.0)
        return (
            torch.as_tensor(sample["fg_points"], dtype=torch.float32),
            radii,
            torch.as_tensor(sample["fg_valid"], dtype=torch.bool),
            probs,
            (probs > 0.5) & _np(sample["point_valid"]).astype(bool),
        )
    batch = {k: (v.unsqueeze(0) if isinstance(v, torch.Tensor) else v) for k, v in sample.items()}
    with torch.no_grad():
        pred = model.predict(
            batch, generator=generator, gate_radius=gate_radius, min_points=min_points
        )
    timings.update({stage: float(sec) for stage, sec in pred.timings.items()})
    return (
        pred.voters[0].cpu(),
        pred.radii[0].cpu(),
        pred.voter_valid[0].cpu(),
        _np(pred.probs[0]),
        _np(pred.foreground[0]).astype(bool),
    )


def _timed(timings: dict[str, float], stage: str, fn, *args):
    t0 = time.perf_counter()
    try:
        return fn(*args)
    finally:
        timings[stage] = time.perf_counter() - t0


def evaluate_sample(
    sample: dict[str, Any],
    model: Any,
    obj: Any,
    cfg: Config,
    generator: torch.Generator | None,
    oracle: bool = False,
    want_detail: bool = False,
    oracle_noise: float = 0.0,
) -> FrameResult:
    """Run the whole inference for one sample (see module docstring) and score it."""
    timings = dict.fromkeys(STAGES, 0.0)
    R_gt, t_gt = _np(sample["R"]).astype(np.float64), _np(sample["t"]).astype(np.float64)
    kp_gt = _np(sample["keypoints_cam"])
    labels = _np(sample["labels"]) > 0.5
    point_valid = _np(sample["point_valid"]).astype(bool)
    row: dict[str, Any] = {  # the columns are declared in rcvbench.columns (FRAME_COLUMNS)
        C.SCENE_ID: int(sample["scene_id"]),
        C.IM_ID: int(sample["im_id"]),
        C.OBJ_ID: int(sample["obj_id"]),
        C.GT_INDEX: int(sample.get("gt_index", -1)),
        C.VISIB_FRACT: float(sample.get("visib_fract", math.nan)),
        C.SYMMETRIC: bool(obj.is_symmetric),
        C.DIAMETER: float(obj.diameter),
        C.FAILED: False,
        C.FAILURE: "",
        C.ICP_RAN: bool(cfg.eval.icp),
    }

    gate = cfg.eval.fg_gate * float(obj.diameter)
    voters, radii, voter_valid, probs, foreground = _predict(
        sample, model, generator, oracle, timings, oracle_noise, gate, cfg.eval.seg_min_points
    )
    pred_fg = (probs >= cfg.eval.seg_threshold) & point_valid  # ED_S's own segmentation
    row[C.MIOU] = float(metrics.miou(pred_fg[point_valid], labels[point_valid]))
    row[C.N_VOTERS] = int(voter_valid.sum())
    exact = oracle and oracle_noise == 0
    row[C.VCS] = 1.0 if exact else _voter_vcs(sample, voters, radii, voter_valid, cfg)
    row.update(_failed_row_metrics(cfg.eval.icp))

    vote = kp_est = pose_est = pose_icp = None
    try:
        vote = _timed(timings, "vote", vote_keypoints, voters, radii, voter_valid, cfg)
        kp_est = _np(vote.keypoints).astype(np.float64)
        row[C.KP_ERR_MM] = float(np.mean(metrics.keypoint_error_mm(kp_est, kp_gt)))
        R, t = _timed(
            timings,
            "fit",
            pose.fit_rigid,
            np.asarray(sample["keypoints_model"], np.float64),
            kp_est,
        )
        pose_est = (_np(R), _np(t))
    except InputError as e:  # no or degenerate voters: a failed row, the run goes on
        row[C.FAILED], row[C.FAILURE] = True, str(e)

    if pose_est is not None:
        row.update(_pose_errors(*pose_est, R_gt, t_gt, obj, ""))
        row[C.R_EST], row[C.T_EST] = pose_est[0].reshape(-1).tolist(), pose_est[1].tolist()
        if cfg.eval.icp:
            scene = _np(sample["points_cam"])[foreground]
            R_icp, t_icp, row[C.ICP_FITNESS], row[C.ICP_RMSE] = _timed(
                timings, "icp", refine_icp, obj, scene, *pose_est, cfg
            )
            pose_icp = (R_icp, t_icp)
            row.update(_pose_errors(R_icp, t_icp, R_gt, t_gt, obj, C.ICP))
            row[C.R_EST + C.ICP] = R_icp.reshape(-1).tolist()
            row[C.T_EST + C.ICP] = t_icp.tolist()
    row[C.CORRECT] = bool(metrics.is_correct(row[C.ERR_ADD_OR_ADDS], obj.diameter))
    add_s_icp = row[C.ERR_ADD_OR_ADDS + C.ICP]
    row[C.CORRECT + C.ICP] = bool(cfg.eval.icp and metrics.is_correct(add_s_icp, obj.diameter))
    row.update({C.stage_seconds(stage): timings[stage] for stage in STAGES})
    row[C.T_TOTAL] = sum(timings.values())
    row[C.FPS] = 1.0 / row[C.T_TOTAL] if row[C.T_TOTAL] > 0 else math.inf

    detail: dict[str, Any] = {}
    if want_detail:  # kept even for a failed row: the accumulators show why it failed
        detail = {
            "points": _np(sample["points_cam"]),
            "probs": probs,
            "labels": labels,
            "voters": _np(voters)[_np(voter_valid).astype(bool)],
            "radii": _np(radii)[_np(voter_valid).astype(bool)],
            "keypoints_gt": kp_gt,
            "pose_gt": (R_gt, t_gt),
            "keypoints_est": kp_est,
            "pose_est": pose_est,
            "pose_icp": pose_icp,
        }
    return FrameResult(row=row, detail=detail)


def _voter_vcs(sample, voters, radii, valid, cfg) -> float:
    """VCS against the radii each predicted voter truly has to the GT keypoints."""
    kp = torch.as_tensor(sample["keypoints_cam"], dtype=torch.float32)
    true_r = torch.cdist(voters.float(), kp)
    return float(metrics.vcs(true_r, radii.float(), cfg.voting.rho, valid))


def _pose_errors(R, t, R_gt, t_gt, obj, suffix: str) -> dict[str, float]:
    add = float(metrics.add(R, t, R_gt, t_gt, obj.points))
    adds = float(metrics.adds(R, t, R_gt, t_gt, obj.points))
    return {
        C.ERR_ADD + suffix: add,
        C.ERR_ADDS + suffix: adds,
        C.ERR_ADD_OR_ADDS + suffix: adds if obj.is_symmetric else add,
    }


# --- summaries and files ---------------------------------------------------------------


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-object and mean summaries of result rows (accuracies in %, AUC in %)."""
    by_obj: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        by_obj.setdefault(int(r[C.OBJ_ID]), []).append(r)
    per_object = {str(o): _summary_of(rs) for o, rs in sorted(by_obj.items())}
    keys = next(iter(per_object.values())).keys() if per_object else []
    mean = {k: float(np.mean([s[k] for s in per_object.values()])) for k in keys}
    return {"objects": per_object, "mean": mean, "n_rows": len(rows)}


def _summary_of(rs: list[dict[str, Any]]) -> dict[str, float]:
    def col(name):
        return np.array([r[name] for r in rs], dtype=np.float64)

    def finite_mean(a):
        return float(np.mean(a[np.isfinite(a)])) if np.isfinite(a).any() else math.nan

    icp = all(r[C.ICP_RAN] for r in rs)  # ICP columns are NaN unless every row ran ICP
    pct = lambda x: 100.0 * x if icp else math.nan  # noqa: E731
    add_s, adds, total = C.ERR_ADD_OR_ADDS, C.ERR_ADDS, col(C.T_TOTAL)
    return {  # the keys are declared in rcvbench.columns (SUMMARY_COLUMNS)
        C.N: float(len(rs)),
        # the row columns: add_s is ADD(S), adds is ADD-S (see rcvbench.columns)
        C.ACC_ADD_OR_ADDS: 100.0 * float(np.mean(col(C.CORRECT))),
        C.AUC_ADDS: 100.0 * metrics.auc(col(adds)),
        C.AUC_ADD_OR_ADDS: 100.0 * metrics.auc(col(add_s)),
        C.ACC_ADD_OR_ADDS + C.ICP: pct(float(np.mean(col(C.CORRECT + C.ICP)))),
        C.AUC_ADDS + C.ICP: pct(metrics.auc(col(adds + C.ICP))) if icp else math.nan,
        C.AUC_ADD_OR_ADDS + C.ICP: pct(metrics.auc(col(add_s + C.ICP))) if icp else math.nan,
        C.MIOU: 100.0 * finite_mean(col(C.MIOU)),
        C.VCS: 100.0 * finite_mean(col(C.VCS)),
        C.KP_ERR_MM: finite_mean(col(C.KP_ERR_MM)),
        C.FAILED: float(np.sum(col(C.FAILED))),
        C.FPS: float(1.0 / np.mean(total)) if np.mean(total) > 0 else math.inf,
        **{C.stage_ms(s): 1000.0 * float(np.mean(col(C.stage_seconds(s)))) for s in STAGES},
    }


def write_results(run_dir: Path, rows: list[dict[str, Any]], summary: dict[str, Any]) -> None:
    """results.parquet, summary.json and bop_results.csv, each written atomically."""
    import pandas as pd

    buf = io.BytesIO()
    pd.DataFrame(rows).to_parquet(buf, index=False)
    atomic_write_bytes(run_dir / "results.parquet", buf.getvalue())
    atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2, sort_keys=True))
    export.write_bop_csv(_bop_rows(rows), run_dir / "bop_results.csv")


def _bop_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The BOP CSV's estimates: one per posed row (after ICP when it ran).

    BOP's ``time`` is per image, the same on every estimate of that image (bop_toolkit
    refuses a file where it differs): the total time of all of the image's rows (its
    failed rows included: their time was spent on the image too)."""
    image_time: dict[tuple[int, int], float] = {}
    for r in rows:
        key = (int(r[C.SCENE_ID]), int(r[C.IM_ID]))
        image_time[key] = image_time.get(key, 0.0) + float(r[C.T_TOTAL])
    out = []
    for r in rows:
        if r[C.FAILED]:
            continue
        suffix = C.ICP if C.R_EST + C.ICP in r else ""
        R = np.asarray(r[C.R_EST + suffix]).reshape(3, 3)
        t = np.asarray(r[C.T_EST + suffix])
        seconds = image_time[(int(r[C.SCENE_ID]), int(r[C.IM_ID]))]
        out.append(
            {  # BOP's CSV fields (rcvbench.export)
                "scene_id": r[C.SCENE_ID],
                "im_id": r[C.IM_ID],
                "obj_id": r[C.OBJ_ID],
                "score": 1.0,
                "R": R,
                "t": t,
                "time": seconds if math.isfinite(seconds) else -1.0,
            }
        )
    return out


class WorstFrames:
    """Keep what the ``n`` frames with the largest ADD error need for their detail
    (bounded memory; a NaN or infinite error counts as the worst; ties: the earlier frame)."""

    def __init__(self, n: int):
        self.n, self._heap = n, []

    def offer(self, index: int, error: float, detail: Any) -> None:
        item = (error if math.isfinite(error) else 1e30, -index, index, detail)
        if len(self._heap) < self.n:
            heapq.heappush(self._heap, item)
        elif self.n and item[:2] > self._heap[0][:2]:
            heapq.heapreplace(self._heap, item)

    def items(self) -> list[tuple[int, Any]]:
        return [(idx, d) for *_, idx, d in sorted(self._heap, reverse=True)]


class BestFrames(WorstFrames):
    """The ``n`` frames with the smallest error (a NaN or infinite one is never among them
    while a finite one is left; ties: the earlier frame)."""

    def offer(self, index: int, error: float, detail: Any) -> None:
        super().offer(index, -error if math.isfinite(error) else -1e30, detail)


# --- the whole split -------------------------------------------------------------------


def evaluate(
    run_dir: str | Path,
    cfg: Config | None = None,
    dataset: Any = None,
    oracle: bool = False,
    recorder: RunRecorder | None = None,
    progress: bool = True,
    out_dir: str | Path | None = None,
    cache_dir: str | Path | None = None,
    oracle_noise: float = 0.0,
) -> dict[str, Any]:
    """Evaluate the trained networks of ``run_dir`` on ``cfg.data.test_split``.

    cfg: defaults to ``run_dir/config.toml``. dataset: as for
    :func:`rcvbench.data.open.sample_source`.
    out_dir: where the result files go (default ``run_dir``), so that evaluation settings
    (ICP, thresholds) can be varied over one trained run. cache_dir: built samples (default
    ``run_dir/cache``).
    oracle: GT foreground and GT radii instead of the networks (no checkpoint needed);
    oracle_noise: Gaussian noise (sigma, metres) on those radii, to measure how precise
    radii must be for voting, the fit and ICP to give correct poses.
    recorder: a :class:`~rcvbench.recording.protocol.RunRecorder` (or None): a summary of
    every frame, full detail for
    the first ``record.detail_first`` frames and, among the others, the
    ``record.detail_worst`` worst by ADD and the ``record.detail_best`` best by ADD(S) error
    (after ICP when it runs): :func:`rcvbench.recording.select_detail_frames`.
    Writes results.parquet, summary.json and bop_results.csv; returns the summary.
    Torch runs on ``train.threads`` threads (0: as many as it has now); the caller's count
    is restored on return.
    """
    from rcvbench import config as config_mod

    run_dir = Path(run_dir)
    cfg = cfg or config_mod.load(run_dir / "config.toml")
    out = Path(out_dir) if out_dir else run_dir
    with runs.torch_threads(cfg.train.threads or torch.get_num_threads()):
        return _evaluate(
            run_dir, cfg, dataset, oracle, recorder, progress, out, cache_dir, oracle_noise
        )


def _evaluate(
    run_dir: Path,
    cfg: Config,
    dataset: Any,
    oracle: bool,
    recorder: RunRecorder | None,
    progress: bool,
    out_dir: Path,
    cache_dir: str | Path | None,
    oracle_noise: float,
) -> dict[str, Any]:
    device = runs.resolve_device(cfg.train.device)
    source = sample_source(cfg, run_dir, dataset, progress, cache_dir)
    record_detail = recorder is not None and recorder.enabled
    first, worst = cfg.record.detail_first, WorstFrames(cfg.record.detail_worst)
    best = BestFrames(cfg.record.detail_best)
    score = C.ERR_ADD_OR_ADDS + (C.ICP if cfg.eval.icp else "")

    rows: list[dict[str, Any]] = []
    for obj_id in cfg.data.objects:
        samples = source(cfg.data.test_split, obj_id)
        obj = samples.model
        model = (
            None
            if oracle
            else runs.load_trained(cfg, run_dir, obj_id, which=cfg.eval.checkpoint, device=device)
        )
        gen = torch.Generator(device=device).manual_seed(
            runs.derive_seed(cfg.seed, obj_id, "eval") % 2**63
        )
        bar = progress_bar(
            len(samples), f"eval obj {obj_id}", enabled=progress, unit="frame", leave=False
        )
        for i in range(len(samples)):
            index = len(rows)
            result = evaluate_sample(
                samples[i],
                model,
                obj,
                cfg,
                gen,
                oracle=oracle,
                want_detail=record_detail,
                oracle_noise=oracle_noise,
            )
            rows.append(result.row)
            if record_detail:
                _record_summary(recorder, index, result.row)
                if index < first:
                    recorder.log_frame_detail(index, _frame_detail(result, obj, samples[i], cfg))
                else:  # only the worst and best few get accumulators, once all are known
                    worst.offer(index, result.row[C.ERR_ADD], (result, obj, samples[i]))
                    best.offer(index, result.row[score], (result, obj, samples[i]))
            key = C.CORRECT + (C.ICP if cfg.eval.icp else "")
            bar.set_postfix(correct=f"{np.mean([r[key] for r in rows]):.2f}")
            bar.update(1)
        bar.close()
    detailed = set()
    for index, (result, obj, sample) in [*worst.items(), *best.items()]:
        if index not in detailed:  # a frame can be both when frames are few
            detailed.add(index)
            recorder.log_frame_detail(index, _frame_detail(result, obj, sample, cfg))
    summary = summarise(rows)
    summary.update(oracle=oracle, run_dir=str(run_dir), config_id=digest(cfg, *SCOPES))
    if oracle:
        summary["oracle_noise"] = oracle_noise
    write_results(out_dir, rows, summary)
    return summary


# Per-frame scalars of the recording: row column -> (recorded name, factor). Each name says
# its unit (rcvbench.recording.metric_unit: one plot per unit): errors in mm, ratios, counts.
RECORDED_METRICS = {
    C.ERR_ADD: ("add_mm", 1000.0),
    C.ERR_ADDS: ("adds_mm", 1000.0),
    C.ERR_ADD_OR_ADDS: ("add_or_adds_mm", 1000.0),
    C.ERR_ADD_OR_ADDS + C.ICP: ("add_or_adds_icp_mm", 1000.0),
    C.KP_ERR_MM: ("kp_err_mm", 1.0),
    C.MIOU: ("miou", 1.0),
    C.VCS: ("vcs", 1.0),
    C.CORRECT: ("correct", 1.0),
    C.CORRECT + C.ICP: ("correct_icp", 1.0),
    C.N_VOTERS: ("n_voters", 1.0),
    C.T_TOTAL: ("t_total_s", 1.0),
}


def _record_summary(recorder: RunRecorder, index: int, row: dict[str, Any]) -> None:
    scalars = {
        name: float(row[k]) * factor
        for k, (name, factor) in RECORDED_METRICS.items()
        if k in row and math.isfinite(float(row[k]))
    }
    icp, add_s = row[C.ICP_RAN], C.ERR_ADD_OR_ADDS
    correct = row[C.CORRECT + (C.ICP if icp else "")]
    text = (
        f"scene {row[C.SCENE_ID]} im {row[C.IM_ID]} obj {row[C.OBJ_ID]}: "
        f"ADD(S) {row[add_s] * 1000:.1f} mm"
        + (f" -> ICP {row[add_s + C.ICP] * 1000:.1f} mm" if icp else "")
        + f", {'correct' if correct else 'WRONG'}"
        + (f" (failed: {row[C.FAILURE]})" if row[C.FAILED] else "")
    )
    recorder.log_frame_summary(index, text=text, **scalars)


ACCUMULATOR_WINDOW = 24  # voxels each side of a voted keypoint kept for the recording


def _frame_detail(
    result: FrameResult, obj: Any, sample: dict[str, Any], cfg: Config
) -> FrameDetail:
    """The recording's FrameDetail. The accumulators are voted again here, outside the timed
    pipeline and only for detail frames, in a window around each voted keypoint: filling
    whole grids costs far more than finding their peaks, and voting is deterministic, so
    the window holds exactly the counts the frame voted with."""
    from rcvbench.recording import AccumulatorGrid, FrameDetail

    d, row = result.detail, result.row
    grids = None
    if d["keypoints_est"] is not None:  # voting ran (the fit may still have failed)
        windows = voting.accumulator_windows(
            torch.as_tensor(d["voters"]),
            torch.as_tensor(d["radii"]),
            cfg.voting.rho,
            torch.as_tensor(d["keypoints_est"]),
            half_voxels=ACCUMULATOR_WINDOW,
            shell=cfg.voting.shell,
            margin_voxels=cfg.voting.margin_voxels,
            voxel_budget=cfg.voting.voxel_budget,
        )
        grids = [AccumulatorGrid(_np(c), _np(o), cfg.voting.rho) for c, o in windows]
    return FrameDetail(
        K=_np(sample["K"]),
        points=d["points"],
        probs=d["probs"],
        gt_labels=d["labels"].astype(np.int32),
        voters=d["voters"],
        accumulators=grids,
        keypoints_gt=d["keypoints_gt"],
        keypoints_est=d.get("keypoints_est"),
        model_points=obj.points,
        pose_gt=d["pose_gt"],
        pose_est=d.get("pose_est"),
        pose_icp=d.get("pose_icp"),
        label=(
            f"scene {row[C.SCENE_ID]} im {row[C.IM_ID]} obj {row[C.OBJ_ID]} "
            f"ADD(S) {row[C.ERR_ADD_OR_ADDS] * 1000:.1f} mm"
        ),
    )


def format_summary(summary: dict[str, Any]) -> str:
    """The summary as a plain-text table: one line per object, then the mean.

    The accuracy columns come twice, under a "before ICP" and an "after ICP" heading (the
    latter ``-`` when ICP did not run); a value that is not a number prints ``-``, as in
    reports. summary.json holds the same numbers, unrounded."""
    accuracy = [
        ("ADD(S)%", C.ACC_ADD_OR_ADDS),
        ("ADD-S AUC", C.AUC_ADDS),
        ("ADD(S) AUC", C.AUC_ADD_OR_ADDS),
    ]
    cols = [("n", C.N, "{:.0f}")]
    cols += [(label, key, "{:.1f}") for label, key in accuracy]
    cols += [(label, key + C.ICP, "{:.1f}") for label, key in accuracy]
    cols += [
        ("mIoU%", C.MIOU, "{:.1f}"),
        ("VCS%", C.VCS, "{:.1f}"),
        ("kp mm", C.KP_ERR_MM, "{:.1f}"),
        ("failed", C.FAILED, "{:.0f}"),
        ("fps", C.FPS, "{:.1f}"),
    ]
    widths = [max(len(label), 5) for label, *_ in cols]
    spans, i = [], 0  # each group's width: its columns and the spaces between them
    for title, n in (("", 1), ("before ICP", len(accuracy)), ("after ICP", len(accuracy))):
        span = sum(widths[i : i + n]) + n - 1
        spans.append(f" {title} ".center(span, "-") if title else " " * span)
        i += n
    head = f"{'object':>8} " + " ".join(f"{c[0]:>{w}}" for c, w in zip(cols, widths))
    lines = [f"{'':>8} {' '.join(spans)}".rstrip(), head, "-" * len(head)]
    entries = [(f"obj {o}", s) for o, s in summary["objects"].items()]
    entries.append(("mean", summary["mean"]))
    for name, s in entries:
        cells = [_cell(s.get(key), fmt) for (_, key, fmt) in cols]
        lines.append(f"{name:>8} " + " ".join(f"{c:>{w}}" for c, w in zip(cells, widths)))
    return "\n".join(lines)


def _cell(value: Any, fmt: str) -> str:
    """A table cell: ``fmt`` of a finite number (inf too: fps of a zero time), else ``-``."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return fmt.format(value)
