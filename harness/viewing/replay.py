"""``fpilco replay``: episode logs (MCAP) to one rerun recording file (``.rrd``), one recording
id per episode, optionally streamed to a local web viewer as well."""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from pathlib import Path

from harness.records.episode import Episode
from harness.records.logs import read_episodes
from harness.viewing.recording import default_blueprint, recording_id_for, write_episode_recording
from harness.viewing.rrd import merge_recordings
from harness.viewing.server import start_viewer_server, wait_until_interrupted


def default_output(first_log: Path) -> Path:
    """``<name>.rrd`` beside the first log (a file ``run/ep.mcap`` or a folder ``run``)."""
    first_log = Path(first_log)
    stem = first_log.stem if first_log.is_file() else first_log.name
    return first_log.parent / f"{stem}.rrd"


def replay(paths: Sequence[Path], out: Path | None = None, serve: bool = False) -> Path | None:
    """Convert episode logs into one rerun recording file, one recording id per episode.

    Args:
        paths: MCAP episode logs or folders of them (read with
            :func:`harness.records.logs.read_episodes`; a truncated or foreign file raises
            :class:`harness.records.logs.LogFormatError`).
        out: the ``.rrd`` to write; default ``<name>.rrd`` beside the first log.
        serve: also stream the recordings to a rerun web viewer served on 127.0.0.1 only, print
            its URL and block until Ctrl-C.

    Returns:
        The ``.rrd`` written.
    """
    if not paths:
        raise ValueError("replay needs at least one episode log or folder")
    sources: list[tuple[Path, int, Episode]] = []
    for path in map(Path, paths):
        if not path.exists():
            raise FileNotFoundError(f"no such episode log or folder: {path}")
        episodes = read_episodes(path)
        if not episodes:
            raise ValueError(f"no episodes in {path}")
        sources.extend((path, position, episode) for position, episode in enumerate(episodes))
    out = Path(out) if out is not None else default_output(Path(paths[0]))
    if out.suffix != ".rrd":
        raise ValueError(f"the recording must be a .rrd file, got {out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    blueprint = default_blueprint(with_belief=any(episode.has_belief for *_, episode in sources))
    server = start_viewer_server() if serve else None
    try:
        grpc_url = None if server is None else server.grpc_url
        if len(sources) == 1:
            path, position, episode = sources[0]
            write_episode_recording(episode, out, recording_id_for(path, position, episode),
                                    blueprint, grpc_url)
        else:
            with tempfile.TemporaryDirectory(prefix="fpilco_replay_") as scratch:
                parts = [
                    write_episode_recording(
                        episode,
                        Path(scratch) / f"part_{index:05d}.rrd",
                        recording_id_for(path, position, episode),
                        blueprint if index == 0 else None,
                        grpc_url,
                    )
                    for index, (path, position, episode) in enumerate(sources)
                ]
                merge_recordings(parts, out)
    except BaseException:
        if server is not None:
            server.close()
        raise
    if server is not None:
        print(f"wrote {out}", flush=True)
        wait_until_interrupted(server)
    return out
