"""A run directory: its paths, its checks, and the small JSON files in it.

RUN_DIR/config.toml          the full config used (re-read by --resume; written atomically once
                             the run's options are validated, again only if a resume changes them)
RUN_DIR/checkpoints/latest.pt  agent weights, optimiser state, counters, trainer state
RUN_DIR/pool/snap_*.pt       the opponent pool (the last `window` snapshots)
RUN_DIR/metrics.jsonl        one JSON line of metrics per collected batch (and one for the
                             evaluation at the end of the run), each with its time/elapsed
RUN_DIR/metrics.rrd          the same metrics (and Elo) as Rerun time series
RUN_DIR/elo.json             the learner's Elo and its evaluation games (survives resume)
RUN_DIR/recordings/          evaluation matches every ``eval.every`` steps and at the end (.rrd)
RUN_DIR/online/              offline agents fine-tuned by self-play: the games they played
                             (an `agents.datasets` trajectory dataset)
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from agents.errors import ArenaError
from arena.training.config import CONFIG_FILE

MIN_FREE_BYTES = 64 * 2**20  #: refuse to start a run with less free disk than this


class TrainError(ArenaError, RuntimeError):
    """A run cannot start or continue (unwritable directory, full disk, nothing to resume, ...)."""


def checkpoint_name(path: str | os.PathLike) -> str | None:
    """The name a checkpoint plays under as a tournament entrant: its run, its algorithm and its
    env steps, as ``RUN-ALGO@STEPS`` (``RUN@STEPS`` where the run directory is named after its
    algorithm, as ``runs/ALGO`` is by default). RUN is the run directory's name for a file in its
    ``checkpoints/`` or ``pool/``, else the file's stem: ``runs/ppo/checkpoints/latest.pt`` after
    20,480 steps plays as ``ppo@20480``, ``runs/big/pool/snap_000040960.pt`` of a SAC run as
    ``big-sac@40960``. None where the file is missing or unreadable (validation says why)."""
    from agents.checkpoint import metadata_of

    path = Path(path)
    try:
        meta = metadata_of(path)
        algo, steps = str(meta["algorithm"]), int(meta["steps"])
    except Exception:
        return None
    full = path.resolve()
    run = full.parent.parent.name if full.parent.name in ("checkpoints", "pool") else path.stem
    return f"{run if run == algo else f'{run}-{algo}'}@{steps}"


class RunDir:
    """Paths and small JSON state of a run directory."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.checkpoints = self.root / "checkpoints"
        self.latest = self.checkpoints / "latest.pt"
        self.pool = self.root / "pool"
        self.metrics = self.root / "metrics.jsonl"
        self.elo = self.root / "elo.json"
        self.config = self.root / CONFIG_FILE
        self.recordings = self.root / "recordings"
        self.online = self.root / "online"

    def prepare(self) -> None:
        """Create the folders; a clear `TrainError` if they can't be written or the disk is full."""
        try:
            for folder in (self.root, self.checkpoints, self.pool, self.recordings):
                folder.mkdir(parents=True, exist_ok=True)
            fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=self.root)  # unique name
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            raise TrainError(f"run directory {self.root} is not writable: {exc}") from None
        free = shutil.disk_usage(self.root).free
        if free < MIN_FREE_BYTES:
            raise TrainError(
                f"only {free / 2**20:.0f} MiB free under {self.root}; "
                f"need {MIN_FREE_BYTES // 2**20} MiB"
            )

    def write_json(self, path: Path, data: Any) -> None:
        """Write `data` as JSON to `path` atomically (temp file, then rename)."""
        self.write_text(path, json.dumps(data, indent=1))

    def write_text(self, path: Path, text: str) -> None:
        """Write `text` to `path` atomically (temp file, then rename): a crash or a full disk
        leaves the old file or the new one, never a cut one."""
        tmp = path.with_suffix(path.suffix + ".tmp")
        try:
            tmp.write_text(text)
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
