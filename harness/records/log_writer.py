"""Writing MCAP episode logs, crash-safe (the layout: :mod:`harness.records.logs`)."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import numpy as np
from mcap.writer import CompressionType, Writer

from algorithms.problem import STATE_NAMES
from harness.records.episode import STATE_DIM, Episode
from harness.records.log_schema import (
    _NANOSECONDS_PER_SECOND,
    _SCHEMA_BYTES,
    CONFIG_METADATA_NAME,
    EPISODE_METADATA_NAME,
    FORMAT_VERSION,
    LIBRARY,
    MESSAGE_ENCODING,
    MJCF_ATTACHMENT_NAME,
    MJCF_MEDIA_TYPE,
    PROFILE,
    SCHEMA_ENCODING,
    STEP_SCHEMA_NAME,
    STEP_TOPIC,
    encode_metadata,
)


def partial_path_for(path: Path) -> Path:
    """The hidden name a log is written under before it is complete."""
    return path.with_name(f".{path.name}.partial")


def _finite_vector(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != shape:
        raise ValueError(f"{name} has shape {array.shape}, expected {shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} has non-finite values: {array}")
    return array


def _float_list(array: np.ndarray) -> list[float]:
    return [float(number) for number in array.reshape(-1)]


@dataclass(frozen=True)
class LoggedStep:
    """One state ``x_t`` of an episode and the action taken from it: one message of the log.

    Attributes:
        time_ns: simulated time of the state (ns), >= 0 and increasing from step to step.
        latent_state: ``(4,)`` noise-free state ``x_t``.
        observation: ``(4,)`` noisy observation ``z_t``.
        action: ``(F,)`` (or a scalar for ``F = 1``) force applied from ``t`` to ``t+1``;
            None for the final state ``x_T``, which must be the last one logged.
        cost: ``c(x_t)``.
        belief_mean: ``(4,)`` filter mean, or None; given at every step or at none.
        belief_cov: ``(4, 4)`` filter covariance, given together with ``belief_mean``.
        frame_valid: whether the camera delivered this frame (a camera that loses frames), or
            None; given at every step or at none.

    :meth:`EpisodeLogWriter.log_step` checks every field.
    """

    time_ns: int
    latent_state: np.ndarray
    observation: np.ndarray
    action: np.ndarray | float | None
    cost: float
    belief_mean: np.ndarray | None = None
    belief_cov: np.ndarray | None = None
    frame_valid: bool | None = None


class EpisodeLogWriter:
    """Streams one episode into an MCAP file; use as a context manager.

    The file appears at ``path`` only when the ``with`` block exits without an exception; until
    then it is written to ``partial_path_for(path)``, which is removed if the block raises.

    Args:
        path: final file name, e.g. ``run/episode_0003.mcap``.
        config: run configuration, stored as the ``"fpilco.config"`` metadata record.
        mjcf: MJCF text of the simulated model (attached as ``cartpole.xml``; ``""`` for none).
        episode_index: index of the episode inside its run.
    """

    def __init__(
        self, path: Path | str, config: Mapping[str, Any], mjcf: str, episode_index: int
    ) -> None:
        if isinstance(episode_index, bool) or not isinstance(episode_index, int | np.integer):
            raise ValueError(f"episode_index must be an int, got {episode_index!r}")
        if episode_index < 0:
            raise ValueError(f"episode_index must be >= 0, got {episode_index}")
        self.path = Path(path)
        self.partial_path = partial_path_for(self.path)
        self.config = encode_metadata(config)
        self.mjcf = mjcf
        self.episode_index = int(episode_index)
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channel_id = 0
        self._num_steps = 0
        self._last_time_ns = -1
        self._action_size: int | None = None
        self._has_belief: bool | None = None
        self._has_frame_valid: bool | None = None
        self._final_logged = False

    @property
    def num_steps(self) -> int:
        """Number of states logged so far."""
        return self._num_steps

    def __enter__(self) -> EpisodeLogWriter:
        if self._stream is not None:
            raise RuntimeError("EpisodeLogWriter is already open")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = open(self.partial_path, "wb")
        try:
            writer = Writer(
                self._stream, compression=CompressionType.ZSTD, enable_data_crcs=True
            )
            writer.start(profile=PROFILE, library=LIBRARY)
            schema_id = writer.register_schema(
                name=STEP_SCHEMA_NAME, encoding=SCHEMA_ENCODING, data=_SCHEMA_BYTES
            )
            self._channel_id = writer.register_channel(
                topic=STEP_TOPIC,
                message_encoding=MESSAGE_ENCODING,
                schema_id=schema_id,
                metadata={"state_order": ",".join(STATE_NAMES)},
            )
            writer.add_metadata(CONFIG_METADATA_NAME, self.config)
            if self.mjcf:
                writer.add_attachment(
                    create_time=0,
                    log_time=0,
                    name=MJCF_ATTACHMENT_NAME,
                    media_type=MJCF_MEDIA_TYPE,
                    data=self.mjcf.encode(),
                )
        except BaseException:
            self._discard()
            raise
        self._writer = writer
        return self

    def log_step(self, step: LoggedStep) -> None:
        """Log the state ``x_t``, ``t = num_steps``, and the action taken from it: one message
        (:mod:`harness.records.logs`). A step refused with ``ValueError`` leaves no trace."""
        if self._writer is None:
            raise RuntimeError("log_step called outside the EpisodeLogWriter context")
        if self._final_logged:
            raise ValueError("the final state (logged without an action) must be the last one")
        message, applied = self._message(step)
        time_ns = message["time_ns"]
        data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
        self._writer.add_message(
            channel_id=self._channel_id,
            log_time=time_ns,
            publish_time=time_ns,
            data=data,
            sequence=self._num_steps,
        )
        self._num_steps += 1
        self._last_time_ns = time_ns
        if applied is None:
            self._final_logged = True
        else:
            self._action_size = applied.size
        self._has_belief = "belief_mean" in message
        self._has_frame_valid = "frame_valid" in message

    def _message(self, step: LoggedStep) -> tuple[dict[str, Any], np.ndarray | None]:
        """The message of ``step``, each field checked for its shape, finiteness and agreement
        with the earlier steps (``ValueError``), and its action as an array (None: the final
        state)."""
        time_ns = self._checked_time(step.time_ns)
        latent = _finite_vector("latent_state", step.latent_state, (STATE_DIM,))
        observed = _finite_vector("observation", step.observation, (STATE_DIM,))
        applied = self._checked_action(step.action)
        step_cost = float(_finite_vector("cost", step.cost, ()))
        has_belief = self._checked_has_belief(step)
        valid = self._checked_frame_valid(step.frame_valid)
        message: dict[str, Any] = {
            "timestamp": {
                "sec": time_ns // _NANOSECONDS_PER_SECOND,
                "nsec": time_ns % _NANOSECONDS_PER_SECOND,
            },
            "time_ns": time_ns,
            "step": self._num_steps,
            "episode": self.episode_index,
            "latent_state": _float_list(latent),
            "observation": _float_list(observed),
            "cost": step_cost,
        }
        if applied is not None:
            message["action"] = _float_list(applied)
        if has_belief:
            mean = _finite_vector("belief_mean", step.belief_mean, (STATE_DIM,))
            cov = _finite_vector("belief_cov", step.belief_cov, (STATE_DIM, STATE_DIM))
            message["belief_mean"] = _float_list(mean)
            message["belief_cov"] = _float_list(cov)
        if valid is not None:
            message["frame_valid"] = valid
        return message, applied

    def _checked_has_belief(self, step: LoggedStep) -> bool:
        """Whether ``step`` has a belief: its mean and covariance given together, at every step
        or at none."""
        if (step.belief_mean is None) != (step.belief_cov is None):
            raise ValueError("belief_mean and belief_cov must be given together")
        has_belief = step.belief_mean is not None
        if self._has_belief is not None and has_belief != self._has_belief:
            raise ValueError("belief_mean/belief_cov must be given at every step or at none")
        return has_belief

    def _checked_frame_valid(self, frame_valid: Any) -> bool | None:
        """``frame_valid`` as a bool (or None), given at every step or at none."""
        if frame_valid is not None:
            if not isinstance(frame_valid, bool | np.bool_):
                raise ValueError(f"frame_valid must be a bool, got {frame_valid!r}")
            frame_valid = bool(frame_valid)
        if self._has_frame_valid is not None and (frame_valid is not None) \
                != self._has_frame_valid:
            raise ValueError("frame_valid must be given at every step or at none")
        return frame_valid

    def _checked_time(self, time_ns: Any) -> int:
        """``time_ns`` as an int, refused unless it is >= 0 and after the previous step's."""
        if isinstance(time_ns, bool) or not isinstance(time_ns, int | np.integer):
            raise ValueError(f"time_ns must be an int number of nanoseconds, got {time_ns!r}")
        time_ns = int(time_ns)
        if time_ns < 0 or time_ns <= self._last_time_ns:
            raise ValueError(
                f"time_ns must be >= 0 and increase from step to step: got {time_ns} after "
                f"{self._last_time_ns}"
            )
        return time_ns

    def _checked_action(self, action: Any) -> np.ndarray | None:
        """``action`` as a finite ``(F,)`` array of the earlier steps' size (None: the final
        state, which the first state cannot be)."""
        if action is None:
            if self._num_steps == 0:
                raise ValueError("the first state needs an action: an episode has at least "
                                 "one step")
            return None
        action_array = np.atleast_1d(np.asarray(action, dtype=np.float64))
        if action_array.ndim != 1 or action_array.size == 0:
            raise ValueError(f"action has shape {np.shape(action)}, expected (F,) with F >= 1")
        if self._action_size is not None and action_array.size != self._action_size:
            raise ValueError(
                f"action has size {action_array.size}, earlier steps had {self._action_size}"
            )
        return _finite_vector("action", action_array, action_array.shape)

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if exc_type is not None:
            self._discard()
            return
        try:
            self._finish()
        except BaseException:
            self._discard()
            raise

    def _finish(self) -> None:
        if self._writer is None or self._stream is None:
            raise RuntimeError("EpisodeLogWriter is not open")
        if not self._final_logged:
            raise ValueError(f"{self.path}: an episode log ends with its final state, logged "
                             "without an action")
        self._writer.add_metadata(
            EPISODE_METADATA_NAME,
            encode_metadata(
                {
                    "format_version": FORMAT_VERSION,
                    "episode_index": self.episode_index,
                    "num_steps": self._num_steps - 1,
                    "action_size": self._action_size,
                    "has_belief": bool(self._has_belief),
                    "has_frame_valid": bool(self._has_frame_valid),
                }
            ),
        )
        self._writer.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        self._stream = None
        self._writer = None
        os.replace(self.partial_path, self.path)
        _fsync_directory(self.path.parent)

    def _discard(self) -> None:
        if self._stream is not None:
            self._stream.close()
        self._stream = None
        self._writer = None
        self.partial_path.unlink(missing_ok=True)


def _fsync_directory(directory: Path) -> None:
    """Make a rename durable (best effort: not every platform can open a folder)."""
    try:
        descriptor = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(descriptor)
    except OSError:
        pass
    finally:
        os.close(descriptor)


def write_episode(
    path: Path | str,
    episode: Episode,
    config: Mapping[str, Any] | None = None,
    mjcf: str | None = None,
) -> Path:
    """Write a whole ``Episode`` as one log; ``config``/``mjcf`` default to the episode's own."""
    path = Path(path)
    with EpisodeLogWriter(
        path,
        config=episode.metadata if config is None else config,
        mjcf=episode.mjcf if mjcf is None else mjcf,
        episode_index=episode.episode_index,
    ) as writer:
        for t in range(episode.num_states):
            writer.log_step(LoggedStep(
                time_ns=int(episode.time_ns[t]),
                latent_state=episode.latent_state[t],
                observation=episode.observation[t],
                action=episode.action[t] if t < episode.num_steps else None,
                cost=float(episode.cost[t]),
                belief_mean=None if episode.belief_mean is None else episode.belief_mean[t],
                belief_cov=None if episode.belief_cov is None else episode.belief_cov[t],
                frame_valid=(None if episode.frame_valid is None
                             else bool(episode.frame_valid[t])),
            ))
    return path
