"""The two architectures of the paper: ``Cascade`` (ED_S then ED_M) and ``Parallel`` (ED_SM).

Cascade (the paper's, Fig. framework2)::

    scene points (B, N, 3), normalised  --ED_S-->  foreground logit (B, N)
      threshold sigmoid >= seg_threshold (optionally gated to its densest part: gate_foreground),
      sample <= M voters with p ~ score                                      (sample_voters)
      voters (B, M, 3) camera metres --normalise_voters--> (B, M, 3), centred, / object radius
      --ED_M--> radii (B, M, K) in object radii  --x object radius--> metres

Parallel (the baseline, Fig. framework1): one ED_SM with 1 + K outputs on the N scene
points; channel 0 is the foreground logit, channels 1..K the radii of every point in the
*scene* normalisation's units (x ``norm_scale`` -> metres). Its voters are its own
thresholded, sampled foreground, and their radii come from the same forward pass.

Units of the regressed radii (our decision; the paper is silent): a network predicts radii
in the units of the cloud it sees. ED_M's voters are re-centred and divided by a fixed
length, the object's radius (half its model diameter; one network per object), so its
targets are metres / object radius (O(1)) and the same surface point always has the same
target. Dividing each cloud by its own extent instead makes the target depend on how much
of the object is visible, and at inference a single false-positive voter far away
inflates every radius with the extent (measured: radii of 1-4 m, accumulators refused).
ED_SM's radii are metres / the scene's scale. Everything leaving :meth:`predict` is in
metres, so VCS and voting use rho in metres.

Training uses :meth:`Cascade.segment` and :meth:`Cascade.regress` (ED_M is fed the GT
foreground, ``fg_points``), and ``Parallel.forward``; evaluation uses ``predict``.
Any registered backend plugs into either (:func:`build_model`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from rcvbench.backends import build_backend
from rcvbench.config import Config, ModelConfig
from rcvbench.errors import ConfigError

STAGES = ("segment", "sample", "regress")
# ED_M's unit of length when the object is not known (a LINEMOD-sized object's radius).
DEFAULT_VOTER_SCALE = 0.1
# Voters further than this many object radii from the voters' centre (false positives at
# inference) are clamped, so that they cannot throw the backend's neighbourhoods off.
VOTER_CLAMP = 3.0


@dataclass
class Prediction:
    """What one forward pass of the pipeline up to voting gives, per batch element.

    probs: (B, N) sigmoid foreground probability of every scene point.
    voters: (B, M, 3) camera-frame metres of the sampled voters (0 where padded).
    radii: (B, M, K) metres (clamped at 0), each voter's predicted distance to each keypoint.
    voter_valid: (B, M) bool; False marks padding (fewer than M points passed the threshold).
    voter_index: (B, M) long index of each voter among the N scene points, -1 where padded.
    foreground: (B, N) bool, the points the voters were drawn from (above the threshold, valid,
    and inside the gate when there is one); ICP aligns the model to them.
    timings: seconds per stage, ``segment``, ``sample``, ``regress`` (whole batch).
    """

    probs: torch.Tensor
    voters: torch.Tensor
    radii: torch.Tensor
    voter_valid: torch.Tensor
    voter_index: torch.Tensor
    foreground: torch.Tensor
    timings: dict[str, float] = field(default_factory=dict)


# --- pieces shared by both architectures -------------------------------------------------


def normalise_voters(
    points: torch.Tensor, valid: torch.Tensor, scale: float | None = None, centre: str = "bbox"
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-cloud normalisation of the voters, batched.

    points: (B, M, 3) metres.  valid: (B, M) bool.  scale: metres, or None.
    centre: "bbox" or "median" (config.VOTER_CENTRES).
    Each cloud is re-centred on its valid points' bounding-box centre (or their per-axis
    median, the lower middle value of an even count) and divided by
    ``scale`` (coordinates clamped to +-VOTER_CLAMP), or, with ``scale=None``, by the
    largest absolute coordinate after centring as ``data.cloud.normalise`` does it (scale 1
    for a single repeated point or an empty cloud; coordinates in [-1, 1]). Padded rows are
    filled with copies of the cloud's valid rows (cyclically), so a backend's
    neighbourhoods see only real geometry; all-padding clouds stay at 0.
    Returns ``points_n`` (B, M, 3) float32, ``center`` (B, 3), ``scale`` (B,) metres.
    """
    points = points.float()
    v = valid.unsqueeze(-1)
    if centre == "median":
        middle = torch.where(v, points, torch.nan).nanmedian(dim=1).values
    elif centre == "bbox":
        big = torch.finfo(points.dtype).max
        lo = torch.where(v, points, big).amin(dim=1)
        hi = torch.where(v, points, -big).amax(dim=1)
        middle = (lo + hi) / 2
    else:
        raise ValueError(f"centre: {centre!r} is not one of bbox, median")
    center = torch.where(valid.any(dim=1)[:, None], middle, torch.zeros_like(middle))
    centred = points - center[:, None, :]
    if scale is None:
        scales = torch.where(v, centred.abs(), 0.0).amax(dim=(1, 2))
        scales = torch.where(scales > 0, scales, torch.ones_like(scales))
        points_n = (centred / scales[:, None, None]).clamp(-1.0, 1.0)
    else:
        scales = torch.full_like(center[:, 0], float(scale))
        points_n = (centred / scales[:, None, None]).clamp(-VOTER_CLAMP, VOTER_CLAMP)
    points_n = torch.where(v, points_n, 0.0)
    return _fill_padding(points_n, valid), center, scales


def _fill_padding(points: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Replace padded rows of (B, M, 3) by the valid rows, repeated in order."""
    if bool(valid.all()):
        return points
    out = points.clone()
    for b in range(points.shape[0]):
        idx = torch.nonzero(valid[b]).squeeze(1)
        pad = torch.nonzero(~valid[b]).squeeze(1)
        if len(idx) and len(pad):
            out[b, pad] = points[b, idx[torch.arange(len(pad), device=idx.device) % len(idx)]]
    return out


# At most this many candidates (every k-th, in index order) are tried as the anchor: an
# untrained ED_S can pass all N points, and N x N distances cost more than the network.
GATE_ANCHORS = 1024


def gate_foreground(
    points: torch.Tensor, candidates: torch.Tensor, weights: torch.Tensor, radius: float
) -> torch.Tensor:
    """The candidates of each cloud that lie within ``radius`` of its densest part.

    points: (B, N, 3) camera metres.  candidates: (B, N) bool.  weights: (B, N) >= 0, the
    foreground probabilities.  radius: metres (<= 0: ``candidates`` unchanged).
    Returns (B, N) bool, a subset of ``candidates``.
    A thresholded ED_S also marks patches of the objects beside the target, and every such
    voter enters ED_M's cloud and votes. Per cloud: the *anchor* is the candidate whose
    ``radius``-ball holds the most candidate weight (the first on a tie; among every k-th
    candidate, k = ceil(n / GATE_ANCHORS), when there are more); the *centre* is the
    per-axis median of the candidates in that ball; the candidates within ``radius`` of the
    centre are kept. Below ~0.45 object diameters the gate cuts the target's own visible
    surface; the presets use 0.5-0.6 (docs/decisions.md, "The foreground gate").
    """
    if radius <= 0:
        return candidates
    keep = torch.zeros_like(candidates)
    for b in range(candidates.shape[0]):
        idx = torch.nonzero(candidates[b]).squeeze(1)
        if len(idx) == 0:
            continue
        c, w = points[b, idx].float(), weights[b, idx].float()
        tries = c[:: math.ceil(len(c) / GATE_ANCHORS)]
        mass = ((torch.cdist(tries, c) <= radius).float() * w).sum(1)
        anchor = tries[int(mass.argmax())]
        ball = (c - anchor).norm(dim=1) <= radius
        centre = c[ball].median(dim=0).values
        keep[b, idx[(c - centre).norm(dim=1) <= radius]] = True
    return keep


def sample_voters(
    probs: torch.Tensor, candidates: torch.Tensor, m: int, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Up to ``m`` voters per cloud among ``candidates``, drawn with probability ~ ``probs``.

    probs: (B, N) foreground probabilities.  candidates: (B, N) bool (above the threshold
    and a valid point).  A cloud with at most ``m`` candidates keeps all of them (in index
    order, no randomness); otherwise ``m`` are drawn without replacement
    (``torch.multinomial`` with ``generator``, on the generator's device).
    Returns ``index`` (B, m) long into N, -1 where padded, and ``valid`` (B, m) bool.
    """
    if generator is None:
        generator = torch.Generator().manual_seed(0)
    b = probs.shape[0]
    index = torch.full((b, m), -1, dtype=torch.long)
    for row in range(b):
        cand = torch.nonzero(candidates[row]).squeeze(1).cpu()
        if len(cand) <= m:
            chosen = cand
        else:
            # A probability of exactly 0 (threshold 0) must still be drawable.
            weights = probs[row, cand].detach().float().clamp_min(1e-12)
            draw = torch.multinomial(
                weights.to(generator.device), m, replacement=False, generator=generator
            )
            chosen = cand[draw.cpu()]
        index[row, : len(chosen)] = chosen
    index = index.to(probs.device)
    return index, index >= 0


def gather_points(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """values (B, N, C) at index (B, M) (-1 -> row 0, to be masked) -> (B, M, C)."""
    safe = index.clamp_min(0)
    return torch.gather(values, 1, safe.unsqueeze(-1).expand(-1, -1, values.shape[-1]))


def _as_batch(sample_or_batch: dict[str, Any]) -> dict[str, Any]:
    """A sample (``points`` (N, 3)) becomes a batch of one; a batch passes through."""
    if sample_or_batch["points"].dim() == 3:
        return sample_or_batch
    return {
        k: v.unsqueeze(0) if isinstance(v, torch.Tensor) else v for k, v in sample_or_batch.items()
    }


def _to_device(batch: dict[str, Any], device: torch.device) -> dict[str, Any]:
    return {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def _device_of(module: nn.Module) -> torch.device:
    return next(module.parameters()).device


class _Clock:
    """Stage timer that waits for CUDA so the numbers mean wall time of the work."""

    def __init__(self, device: torch.device):
        self.cuda = device.type == "cuda"
        self.timings: dict[str, float] = {}
        self._t = time.perf_counter()

    def lap(self, stage: str) -> None:
        if self.cuda:
            torch.cuda.synchronize()
        now = time.perf_counter()
        self.timings[stage] = now - self._t
        self._t = now


def _foreground(
    probs: torch.Tensor,
    batch: dict[str, Any],
    threshold: float,
    gate_radius: float,
    min_points: int = 0,
) -> torch.Tensor:
    """(B, N) bool: valid points with ``probs >= threshold`` (at least the ``min_points``
    most probable: :func:`at_least`), gated (:func:`gate_foreground`)."""
    valid = batch["point_valid"].bool() if "point_valid" in batch else torch.ones_like(probs).bool()
    cand = at_least(probs, (probs >= threshold) & valid, valid, min_points)
    return gate_foreground(batch["points_cam"], cand, probs, gate_radius)


def at_least(
    probs: torch.Tensor, candidates: torch.Tensor, valid: torch.Tensor, k: int
) -> torch.Tensor:
    """The candidates of each cloud, or its ``k`` most probable valid points where it has
    fewer than ``k`` candidates (``eval.seg_min_points``; all its valid points where it has
    fewer than ``k``).

    probs: (B, N) foreground probabilities.  candidates, valid: (B, N) bool, candidates a
    subset of valid.  k: >= 0 (0: the candidates unchanged).  Returns (B, N) bool.
    Ties at the k-th probability go to the lower index (a stable sort).
    """
    if k <= 0:
        return candidates
    few = candidates.sum(1) < k  # (B,)
    if not bool(few.any()):
        return candidates
    score = probs.float().masked_fill(~valid, -math.inf)
    order = torch.sort(score, dim=1, descending=True, stable=True).indices[
        :, : min(k, score.shape[1])
    ]
    top = torch.zeros_like(candidates).scatter_(1, order, True) & valid
    return torch.where(few[:, None], top, candidates)


# --- the architectures -------------------------------------------------------------------


_AUTOCAST = {"float32": None, "bfloat16": torch.bfloat16}  # config.PRECISIONS -> dtype


def run_network(net: nn.Module, points: torch.Tensor, precision: str = "float32") -> torch.Tensor:
    """``net(points, None)`` with its dense layers in ``precision`` (``model.seg_precision``,
    ``model.reg_precision``).

    points: (B, N, 3) -> the backend's (B, N, C), always float32. "bfloat16" runs the
    forward under ``torch.autocast`` (matmuls in bfloat16, weights and their gradients
    float32), so losses and everything after the network see float32.
    """
    dtype = _AUTOCAST[precision]
    if dtype is None:
        return net(points, None)
    with torch.autocast(points.device.type, dtype=dtype):
        out = net(points, None)
    return out.float()


def native_bfloat16(device: torch.device) -> bool:
    """Whether ``device`` computes bfloat16 GEMMs natively: CUDA, or a CPU with AVX512-BF16
    or AMX. Elsewhere oneDNN emulates them and a network in bfloat16 trains slower than in
    float32 (up to ~40x on an AVX2-only core; same results either way)."""
    if device.type != "cpu":
        return True
    checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(getattr(torch.cpu, name, lambda: False)() for name in checks)


class Cascade(nn.Module):
    """RCVPose3D: ED_S segments the scene, ED_M regresses K radii on the foreground only.

    seg_net: backend (B, N, 3) -> (B, N, 1).  reg_net: backend (B, M, 3) -> (B, M, K).
    n_foreground: M, the most voters sampled at inference.  seg_threshold: default
    foreground threshold on the sigmoid probability.  voter_centre: where each voter cloud
    is centred for ED_M (:func:`normalise_voters`).  voter_scale: ED_M's unit of length
    in metres, the object's radius (see the module docstring): a float64 buffer () of the
    cascade, so it moves and is saved with the model but is no part of ``reg_net``'s state
    dict, which an ED_M checkpoint holds beside it (``rcvbench.runs.load_network``).
    seg_precision, reg_precision: the dtype of ED_S's and ED_M's dense layers
    (:func:`run_network`).
    """

    architecture = "cascade"

    def __init__(
        self,
        seg_net: nn.Module,
        reg_net: nn.Module,
        n_foreground: int,
        n_keypoints: int,
        seg_threshold: float = 0.5,
        voter_scale: float = DEFAULT_VOTER_SCALE,
        voter_centre: str = "bbox",
        seg_precision: str = "float32",
        reg_precision: str = "float32",
    ):
        super().__init__()
        self.voter_centre = voter_centre
        self.seg_precision, self.reg_precision = seg_precision, reg_precision
        self.seg_net = seg_net
        self.reg_net = reg_net
        self.n_foreground = n_foreground
        self.n_keypoints = n_keypoints
        self.seg_threshold = seg_threshold
        # float64: the radius exactly as it came from the object (a Python float)
        self.register_buffer("voter_scale", torch.tensor(float(voter_scale), dtype=torch.float64))

    def networks(self) -> dict[str, nn.Module]:
        """The separately trained networks, by the name their checkpoints use."""
        return {"ed_s": self.seg_net, "ed_m": self.reg_net}

    def segment(self, points: torch.Tensor) -> torch.Tensor:
        """ED_S: points (B, N, 3) normalised scene -> foreground logits (B, N)."""
        return run_network(self.seg_net, points, self.seg_precision).squeeze(-1)

    def regress(self, fg_points_n: torch.Tensor) -> torch.Tensor:
        """ED_M: fg_points_n (B, M, 3) re-normalised voters -> radii (B, M, K) in their units."""
        return run_network(self.reg_net, fg_points_n, self.reg_precision)

    def regress_voters(
        self, voters: torch.Tensor, valid: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """ED_M on voters in metres: normalise each cloud, regress, keep the scale.

        voters: (B, M, 3) camera metres.  valid: (B, M) bool.
        Returns radii (B, M, K) in units of ``voter_scale`` (x ``scale`` -> metres; 0 for
        clouds without a valid voter, which ED_M never sees) and scale (B,) metres.
        """
        radii = voters.new_zeros(*valid.shape, self.n_keypoints)
        scale = voters.new_ones(valid.shape[0])
        rows = torch.nonzero(valid.any(dim=1)).squeeze(1)  # clouds with at least one voter
        unit = float(self.voter_scale)
        if len(rows) == len(valid):
            voters_n, _, scale = normalise_voters(voters, valid, unit, self.voter_centre)
            radii = self.regress(voters_n)
        elif len(rows):
            voters_n, _, scale_rows = normalise_voters(
                voters[rows], valid[rows], unit, self.voter_centre
            )
            radii = radii.index_put((rows,), self.regress(voters_n))
            scale = scale.index_put((rows,), scale_rows)
        return radii, scale

    @torch.no_grad()
    def predict(
        self,
        batch: dict[str, Any],
        generator: torch.Generator | None = None,
        threshold: float | None = None,
        gate_radius: float = 0.0,
        min_points: int = 0,
    ) -> Prediction:
        """The cascade up to voting. ``batch`` (or one sample) needs ``points`` (B, N, 3)
        normalised, ``points_cam`` (B, N, 3) metres and optionally ``point_valid`` (B, N).
        gate_radius: metres, voters only from the foreground's densest part
        (:func:`gate_foreground`; ``eval.fg_gate`` x the object's diameter); 0: no gate.
        min_points: at least this many foreground points, the most probable
        (:func:`at_least`; ``eval.seg_min_points``); 0: the thresholded ones only."""
        batch = _to_device(_as_batch(batch), _device_of(self))
        threshold = self.seg_threshold if threshold is None else threshold
        points = batch["points"].float()
        clock = _Clock(points.device)

        probs = torch.sigmoid(self.segment(points))
        clock.lap("segment")

        fg = _foreground(probs, batch, threshold, gate_radius, min_points)
        index, valid = sample_voters(probs, fg, self.n_foreground, generator)
        voters = gather_points(batch["points_cam"].float(), index)
        voters = torch.where(valid.unsqueeze(-1), voters, 0.0)
        clock.lap("sample")

        radii, scale = self.regress_voters(voters, valid)
        # A distance cannot be negative: an undertrained head's negative output means "here".
        radii = torch.where(valid.unsqueeze(-1), radii * scale[:, None, None], 0.0).clamp_min(0)
        clock.lap("regress")
        return Prediction(probs, voters, radii, valid, index, fg, clock.timings)


class Parallel(nn.Module):
    """The multitask baseline: one ED_SM with 1 + K outputs on all N scene points.

    net: backend (B, N, 3) -> (B, N, 1 + K); channel 0 the foreground logit, 1..K radii in
    the scene normalisation's units. precision: ED_SM's dense layers (``model.seg_precision``).
    """

    architecture = "parallel"

    def __init__(
        self,
        net: nn.Module,
        n_foreground: int,
        n_keypoints: int,
        seg_threshold: float = 0.5,
        precision: str = "float32",
    ):
        super().__init__()
        self.net = net
        self.precision = precision
        self.n_foreground = n_foreground
        self.n_keypoints = n_keypoints
        self.seg_threshold = seg_threshold

    def networks(self) -> dict[str, nn.Module]:
        return {"ed_sm": self.net}

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """ED_SM: points (B, N, 3) -> logits (B, N), radii (B, N, K) in scene units."""
        out = run_network(self.net, points, self.precision)
        return out[..., 0], out[..., 1:]

    def segment(self, points: torch.Tensor) -> torch.Tensor:
        """Foreground logits (B, N) (runs the whole ED_SM)."""
        return self(points)[0]

    @torch.no_grad()
    def predict(
        self,
        batch: dict[str, Any],
        generator: torch.Generator | None = None,
        threshold: float | None = None,
        gate_radius: float = 0.0,
        min_points: int = 0,
    ) -> Prediction:
        """As :meth:`Cascade.predict`; also needs ``norm_scale`` (B,) of the scene cloud."""
        batch = _to_device(_as_batch(batch), _device_of(self))
        threshold = self.seg_threshold if threshold is None else threshold
        points = batch["points"].float()
        clock = _Clock(points.device)

        logits, radii_all = self(points)
        probs = torch.sigmoid(logits)
        clock.lap("segment")

        fg = _foreground(probs, batch, threshold, gate_radius, min_points)
        index, valid = sample_voters(probs, fg, self.n_foreground, generator)
        voters = gather_points(batch["points_cam"].float(), index)
        voters = torch.where(valid.unsqueeze(-1), voters, 0.0)
        clock.lap("sample")

        scale = torch.as_tensor(batch["norm_scale"], device=points.device).float().reshape(-1)
        radii = gather_points(radii_all, index) * scale[:, None, None]
        radii = torch.where(valid.unsqueeze(-1), radii, 0.0).clamp_min(0)  # as in Cascade
        clock.lap("regress")
        return Prediction(probs, voters, radii, valid, index, fg, clock.timings)


def init_seg_prior(net: nn.Module, m: ModelConfig) -> nn.Module:
    """Start the foreground logit (output channel 0) at log(p / (1 - p)), p = m.seg_prior.

    The output layer is the backend's last Linear / Conv1d; its bias for channel 0 is set,
    its weights are kept, so the untrained network's mean foreground probability is about
    p instead of 0.5. ``seg_prior = 0`` leaves the backend's init (the paper's).
    """
    if m.seg_prior <= 0.0:
        return net
    layers = [mod for mod in net.modules() if isinstance(mod, (nn.Linear, nn.Conv1d))]
    if not layers or layers[-1].bias is None:
        raise ConfigError(
            f"model.seg_prior: backend {m.backend!r} has no output bias to start from "
            "(use seg_prior = 0)"
        )
    with torch.no_grad():
        layers[-1].bias[0] = math.log(m.seg_prior / (1.0 - m.seg_prior))
    return net


def build_model(cfg: Config, object_diameter: float | None = None) -> Cascade | Parallel:
    """The architecture ``cfg.model.architecture`` with backend ``cfg.model.backend``.

    object_diameter: metres, of the object the networks are for; the cascade's ED_M works
    in units of half of it (DEFAULT_VOTER_SCALE when None).
    Input features: none (xyz only, ``in_channels = 0``), as in the paper's pure point cloud.
    """
    m, d = cfg.model, cfg.data
    k = d.n_keypoints
    if m.architecture == "cascade":
        seg_net = init_seg_prior(build_backend(m.backend, 0, 1, m.size, m.seg_radius_scale), m)
        reg_net = build_backend(m.backend, 0, k, m.size, m.reg_radius_scale)
        scale = DEFAULT_VOTER_SCALE if object_diameter is None else object_diameter / 2
        return Cascade(
            seg_net,
            reg_net,
            d.n_foreground,
            k,
            cfg.eval.seg_threshold,
            scale,
            m.voter_centre,
            m.seg_precision,
            m.reg_precision,
        )
    net = init_seg_prior(build_backend(m.backend, 0, 1 + k, m.size, m.seg_radius_scale), m)
    return Parallel(net, d.n_foreground, k, cfg.eval.seg_threshold, m.seg_precision)


__all__ = [
    "Prediction",
    "Cascade",
    "Parallel",
    "build_model",
    "run_network",
    "native_bfloat16",
    "normalise_voters",
    "sample_voters",
    "gate_foreground",
    "gather_points",
    "STAGES",
]
