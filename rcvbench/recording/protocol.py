"""What the stages call on a recorder, as :class:`typing.Protocol` types, so that ``train``,
``evaluate`` and ``pipeline`` need not know which recorder they were given:
:class:`rcvbench.recording.Recorder` (Rerun), :class:`rcvbench.recording.NullRecorder`
(recording off), or anything with these methods (``rcvbench.devicecheck``'s step timer)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:
    from rcvbench.recording.detail import FrameDetail


@runtime_checkable
class TrainingRecorder(Protocol):
    """What training logs (:func:`rcvbench.train.fit`): scalars at every optimiser step and
    every epoch; ``network`` names the object and network, ``"obj_<id:06d>/<ed_s|ed_m|ed_sm>"``."""

    def log_step(self, step: int, network: str, **scalars: float) -> None: ...

    def log_epoch(self, epoch: int, network: str, **scalars: float) -> None: ...


@runtime_checkable
class RunRecorder(TrainingRecorder, Protocol):
    """A whole run's recorder (:func:`rcvbench.pipeline.run`, :func:`rcvbench.evaluate.evaluate`):
    the training curves, then a summary of every evaluated frame and the detail of a few.

    enabled: whether anything is kept; False (recording off) and evaluate builds no
    :class:`~rcvbench.recording.FrameDetail` at all.
    """

    enabled: bool

    def log_history(self, network: str, rows: Sequence[Mapping[str, Any]]) -> int: ...

    def log_frame_summary(
        self, frame_index: int, text: str | None = None, **scalars: float
    ) -> None: ...

    def log_frame_detail(self, frame_index: int, detail: FrameDetail) -> None: ...


__all__ = ["TrainingRecorder", "RunRecorder"]
