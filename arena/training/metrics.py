"""Where a run's metrics go: one JSON line per batch (RUN_DIR/metrics.jsonl) and Rerun time
series (RUN_DIR/metrics.rrd; metrics.N.rrd after the N-th resume, since Rerun files are not
appended to). If Rerun cannot write, the JSON lines still do. On resume the JSON lines after the
checkpoint's step are dropped (`MetricsLog.truncate`), so no step appears twice.

Every line also holds ``time/elapsed``: wall-clock seconds of the run so far, summed over its
resumes (the time between a stop and its resume does not count, nor the work a resume rolled
back), so curves can be drawn against wall time (`arena plot --x time`).
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

ELAPSED = "time/elapsed"


class MetricsLog:
    """Appends metric dicts to ``metrics.jsonl`` and logs them as Rerun scalars."""

    def __init__(self, root: Path, *, resumes: int = 0):
        self.jsonl = root / "metrics.jsonl"
        self.rrd = root / (f"metrics.{resumes}.rrd" if resumes else "metrics.rrd")
        self.recording_id = str(root)
        self._stream: Any = None  # None: not opened yet; False: Rerun unavailable
        self._start = time.monotonic() - _last_elapsed(self.jsonl)

    def write(self, metrics: dict[str, Any]) -> None:
        """One line of `metrics` (NaN written as null) and ``time/elapsed``; numbers also go to
        Rerun at ``steps``."""
        line = {
            k: None if isinstance(v, float) and math.isnan(v) else v for k, v in metrics.items()
        }
        line.setdefault(ELAPSED, round(time.monotonic() - self._start, 3))
        with self.jsonl.open("a") as f:
            f.write(json.dumps(line) + "\n")
        stream = self._rerun()
        if stream is None:
            return
        import rerun as rr

        stream.set_time("step", sequence=int(metrics.get("steps", 0)))
        for k, v in metrics.items():
            if (
                isinstance(v, int | float)
                and math.isfinite(v)
                and k not in ("steps", "frames", ELAPSED)
            ):
                stream.log(k, rr.Scalars(float(v)))

    def truncate(self, step: int) -> int:
        """Drop the rows after `step` (and any line cut short by a crash) from metrics.jsonl,
        atomically: a resume rolls the run back to its checkpoint, and rows of the work undone
        would otherwise appear twice. Returns how many rows were dropped."""
        if not self.jsonl.exists():
            return 0
        kept, dropped = [], 0
        for line in self.jsonl.read_text().splitlines():
            try:
                row = json.loads(line)
                keep = float(row.get("steps", 0) or 0) <= step
            except (ValueError, AttributeError, TypeError):
                keep = False
            if keep:
                kept.append(line + "\n")
            elif line.strip():
                dropped += 1
        if dropped:
            tmp = self.jsonl.with_suffix(".jsonl.tmp")
            tmp.write_text("".join(kept))
            os.replace(tmp, self.jsonl)
            log.info("%s: dropped %d rows after step %d (rolled back)", self.jsonl, dropped, step)
            self._start = time.monotonic() - _last_elapsed(self.jsonl)  # the clock rolls back too
        return dropped

    def _rerun(self):
        if self._stream is None:
            try:
                import rerun as rr

                self._stream = rr.RecordingStream("arena-train", recording_id=self.recording_id)
                self._stream.save(str(self.rrd))
            except Exception as exc:  # metrics still go to metrics.jsonl
                log.warning("no Rerun metrics: %s", exc)
                self._stream = False
        return self._stream or None


def _last_elapsed(path: Path) -> float:
    """The ``time/elapsed`` of the last line of an existing metrics file (0 if none)."""
    try:
        with path.open("rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - 65_536))  # the tail holds the last lines
            lines = f.read().decode(errors="replace").splitlines()
    except OSError:
        return 0.0
    for text in reversed(lines):
        try:
            value = json.loads(text).get(ELAPSED)
        except (ValueError, AttributeError):
            continue
        if isinstance(value, int | float):
            return float(value)
    return 0.0
