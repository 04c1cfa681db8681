"""What an ingest says about one input: the report, the stream checks and the sync report."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from irdp_data.errors import MissingStreamError

if TYPE_CHECKING:  # light to import: the batch reports failures before the pipeline has loaded
    from irdp_data.ingest.rows import RowWriter
    from irdp_data.ingest.streams import StreamChoice
    from irdp_data.ingest_config import IngestConfig
    from irdp_data.sync import GridSync, StampCleaner

__all__ = ["IngestReport", "announce_repairs", "check_streams", "sync_report", "wrench_report"]


@dataclass
class IngestReport:
    """What happened to one input."""

    source: str
    status: str  # "ingested", "skipped" or "failed"
    message: str = ""  # the one-line summary or error
    n_steps: int = 0
    episode: int | None = None  # index in the dataset
    seconds: float = 0.0
    warnings: list[str] = field(default_factory=list)
    provenance: dict[str, Any] = field(default_factory=dict)


def check_streams(file: str, choice: StreamChoice, cleaners: dict[str, StampCleaner], sync: GridSync) -> None:
    """Refuse a recording whose streams are too short to make an episode."""
    for kind, cleaner in cleaners.items():
        if cleaner.stats.kept < 2:
            raise MissingStreamError(
                f"{kind} stream has {cleaner.stats.kept} usable message(s): too short to ingest",
                file=file,
                topic=choice.topics[kind],
            )
    if sync.rows_emitted < 2:
        raise MissingStreamError(
            f"the streams overlap for less than one grid step ({sync.rows_emitted} row): too short to ingest",
            file=file,
        )


def sync_report(
    cfg: IngestConfig, choice: StreamChoice, cleaners: dict[str, StampCleaner], sync: GridSync
) -> dict[str, Any]:
    """The grid and what each stream looked like, stored in the episode's provenance."""
    report: dict[str, Any] = {
        "grid": {
            "rate_hz": cfg.rate_hz,
            "rows": sync.rows_emitted,
            "t_start_ns": sync.t0_ns,
            "t_end_ns": sync.t0_ns + (sync.rows_emitted - 1) * sync.period_ns,
        },
        "streams": {kind: {"topic": choice.topics[kind], **c.stats.report()} for kind, c in cleaners.items()},
    }
    if "camera" in choice.topics:
        report["camera"] = sync.camera_report()
    return report


def announce_repairs(warn: Callable[[str], None], topic: str, st: dict[str, Any]) -> None:
    """Warn about the stamps the cleaner put back in order or dropped."""
    if st["reordered"]:
        warn(
            f"topic {topic}: {st['reordered']} header stamps arrived out of order (up to "
            f"{st['max_lateness_ms']:.1f} ms late) and were put back in stamp order"
        )
    if st.get("outliers_dropped"):
        warn(
            f"topic {topic}: {st['outliers_dropped']} lone header stamp(s) far ahead of their neighbours dropped "
            f"(the first at t={st['first_outlier_ns'] / 1e9:.6f}s): a corrupt stamp, not data"
        )
    if st["duplicates_dropped"]:
        warn(f"topic {topic}: {st['duplicates_dropped']} repeated header stamps dropped (first message kept)")


def wrench_report(rows: RowWriter, cfg: IngestConfig, warn: Callable[[str], None]) -> dict[str, Any]:
    """The wrench's correction and its force at rest before and after it, for the provenance;
    a warning when the corrected force at rest exceeds f_min."""
    from irdp_data.rest_force import force_at_rest, rest_warning

    t, pos, quat, raw_f, f = rows.rest.arrays()
    rest = force_at_rest(t, pos, quat, f, params=cfg.stiffness)
    raw = force_at_rest(t, pos, quat, raw_f, params=cfg.stiffness)
    text = rest_warning(rest)
    if text is not None:
        warn(text)
    correction = rows.start_bias.correction if rows.start_bias else None
    out: dict[str, Any] = (correction or rows.correction).as_dict()
    if rows.start_bias is not None:
        report = out["bias_auto"] = rows.start_bias.report
        if report.get("bias") is None:
            warn(f"--wrench-bias auto: {report['why']}; no bias subtracted")
        elif report["force_spread_n"] > cfg.stiffness.f_min_n:
            warn(
                f"--wrench-bias auto: the force changes by {report['force_spread_n']:.2f} N over the still start "
                "it was taken from: was the tool touching something?"
            )
    out["force_at_rest"] = {
        "force_n": _finite(rest.force_n),
        "rest_s": round(rest.rest_s, 3),
        "vt_error_m": _finite(rest.vt_error_m),
        "uncorrected_force_n": _finite(raw.force_n),
    }
    return out


def _finite(x: float) -> float | None:
    return None if x != x else round(float(x), 6)  # JSON has no NaN
