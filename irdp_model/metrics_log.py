"""Where a training run's scalars go: metrics.jsonl always, TensorBoard and Weights & Biases when installed.

One `MetricsLogger.log(step, row)` per log step or validation writes the same numbers to
- `OUT/metrics.jsonl`: one JSON row `{"step": ..., **row}` (no dependency; what the tests read);
- TensorBoard event files in `OUT` itself (beside metrics.jsonl, so `tensorboard --logdir runs/`
  lists every run folder), when the optional `tensorboard` package is installed
  (`pip install 'irdp[tensorboard]'`); tags are the row's keys (`loss`, `val_loss`, ...), prefixed
  with the stage in a multi-stage run (`at/loss`, `ldp/loss` for RDP);
- a Weights & Biases run (`--wandb PROJECT`, `wandb.init(project=..., dir=OUT)`), only when asked;
  without the `wandb` package that is a one-line ConfigError. WANDB_MODE etc. are wandb's own.

Only rank 0 of a distributed run logs (`enabled=False` elsewhere).
(Not named `logging.py`: run as a script from inside `irdp_model/`, that would shadow the standard
library's `logging` for torch.)
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from irdp_data.errors import ConfigError

__all__ = ["MetricsLogger", "TENSORBOARD_HINT", "require_wandb"]

TENSORBOARD_HINT = "pip install 'irdp[tensorboard]'"


def require_wandb(project: str | None) -> Any:
    """The wandb module when `project` is given (None otherwise); a one-line ConfigError without the package."""
    if project is None:
        return None
    try:
        import wandb
    except ImportError:
        raise ConfigError(f"--wandb {project}: the wandb package is not installed (pip install wandb)") from None
    return wandb


def _scalars(row: dict[str, Any]) -> dict[str, float]:
    """The row's finite numbers (bools and strings are left to the JSON file)."""
    return {
        k: float(v)
        for k, v in row.items()
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    }


class MetricsLogger:
    """Writes each metrics row to every enabled sink; `close()` ends them (also as a context manager)."""

    def __init__(
        self,
        out: str | Path,
        *,
        enabled: bool = True,
        wandb_project: str | None = None,
        config: dict[str, Any] | None = None,
        resume_step: int | None = None,
    ) -> None:
        self.out = Path(out)
        self.enabled = enabled
        self.jsonl = self.out / "metrics.jsonl"
        self._tb: Any = None
        self._wandb: Any = None
        if not enabled:
            return
        wandb = require_wandb(wandb_project)
        if wandb is not None:
            self._wandb = wandb.init(project=wandb_project, dir=str(self.out), config=config)
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # torch raises this when the tensorboard package is missing
            SummaryWriter = None
        if SummaryWriter is not None:
            # On resume from the checkpoint of step n, the events a stopped run wrote after step n
            # are dropped (TensorBoard purges steps >= purge_step), so the curves do not fork.
            purge = None if resume_step is None else resume_step + 1
            self._tb = SummaryWriter(log_dir=str(self.out), purge_step=purge)

    def where(self) -> str:
        """One line for the user saying where the logs are."""
        parts = [f"metrics: {self.jsonl}"]
        if self._tb is not None:
            parts.append(f"TensorBoard: tensorboard --logdir {self.out}")
        else:
            parts.append(f"TensorBoard off ({TENSORBOARD_HINT})")
        if self._wandb is not None:
            parts.append(f"wandb: {getattr(self._wandb, 'url', None) or self._wandb.dir}")
        return "; ".join(parts)

    def log(self, step: int, row: dict[str, Any], stage: str | None = None, step_offset: int = 0) -> None:
        """One row at `step`. A multi-stage run (RDP) names the `stage`: its JSON row carries
        `"stage"`, its TensorBoard / wandb tags are `STAGE/key` at step `step_offset + step` (one
        increasing axis over the stages, as TensorBoard's resume purge and wandb need)."""
        if not self.enabled:
            return
        head = {"step": step} if stage is None else {"stage": stage, "step": step}
        with open(self.jsonl, "a") as f:
            f.write(json.dumps({**head, **row}) + "\n")
        scalars = _scalars(row)
        if stage is not None:
            scalars = {f"{stage}/{key}": value for key, value in scalars.items()}
        if self._tb is not None:
            for key, value in scalars.items():
                self._tb.add_scalar(key, value, global_step=step_offset + step)
            self._tb.flush()  # a crashed run keeps its curves (a log row every few steps: cheap)
        if self._wandb is not None:
            self._wandb.log(scalars, step=step_offset + step)

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()
            self._tb = None
        if self._wandb is not None:
            self._wandb.finish()
            self._wandb = None

    def __enter__(self) -> MetricsLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
