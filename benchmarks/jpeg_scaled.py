"""The scaled JPEG decoding against a full decode + INTER_AREA resize (not a test).

  python benchmarks/jpeg_scaled.py                 # the ingest benchmark's 1-minute recording
  python benchmarks/jpeg_scaled.py REC [REC ...] --frames 22 --size 320x240 160x120

For each recording's first `--frames` JPEG frames and each target size: milliseconds a frame on
one thread (`time.thread_time`) for `images.decode_compressed(..., scaled=False)` and
`scaled=True`, and how far the scaled pixels are from the full decode's: mean, 99th percentile
and largest absolute difference [grey levels], the share of equal values, PSNR. A table row per
(recording, size), kept in RESULTS.md.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _results import markdown_table, write_section

from irdp_data.images import decode_compressed, jpeg_scale, jpeg_size_wh
from irdp_data.ingest_config import parse_image_size
from irdp_data.readers import open_recording

DEFAULT_REC = Path(tempfile.gettempdir()) / "irdp-bench-ingest" / "long_1min.mcap"  # written by benchmarks/ingest.py


def jpeg_frames(path: Path, n: int) -> list[bytes]:
    """The first `n` JPEG payloads of the recording's first CompressedImage topic."""
    with open_recording(path) as rec:
        topics = [t.name for t in rec.topics if t.msgtype.endswith("CompressedImage")]
        if not topics:
            raise SystemExit(f"{path}: no CompressedImage topic")
        out: list[bytes] = []
        for raw in rec.messages(topics[:1]):
            data = bytes(raw.msg.data)
            if jpeg_size_wh(data) is not None:
                out.append(data)
            if len(out) >= n:
                break
    return out


def ms_per_frame(jpegs: list[bytes], size_wh: tuple[int, int], scaled: bool) -> tuple[float, list[np.ndarray]]:
    decode_compressed("jpeg", jpegs[0], size_wh, scaled=scaled)  # warm
    t0 = time.thread_time()
    out = [decode_compressed("jpeg", j, size_wh, scaled=scaled) for j in jpegs]
    return (time.thread_time() - t0) / len(jpegs) * 1e3, out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recordings", nargs="*", type=Path, help=f"recordings with JPEG frames (default {DEFAULT_REC})")
    p.add_argument("--frames", type=int, default=120, help="frames per recording (default 120)")
    p.add_argument(
        "--size", nargs="+", default=["320x240", "160x120"], help="target sizes WxH (default 320x240 160x120)"
    )
    args = p.parse_args()
    rows = []
    for path in args.recordings or [DEFAULT_REC]:
        jpegs = jpeg_frames(path, args.frames)
        wh = jpeg_size_wh(jpegs[0])
        assert wh is not None
        for size in args.size:
            target = parse_image_size(size)
            full_ms, full = ms_per_frame(jpegs, target, False)
            scaled_ms, scaled = ms_per_frame(jpegs, target, True)
            d = np.concatenate([np.abs(a.astype(np.int16) - b.astype(np.int16)).ravel() for a, b in zip(scaled, full)])
            mse = float(np.mean(d.astype(np.float64) ** 2))
            psnr = 10 * np.log10(255**2 / mse) if mse else float("inf")
            rows.append(
                [
                    f"{path.name}, {len(jpegs)} frames {wh[0]}x{wh[1]}",
                    size,
                    f"{full_ms:.2f}",
                    f"{scaled_ms:.2f} (scale {jpeg_scale(wh, target)})",
                    f"{d.mean():.2f} / {np.percentile(d, 99):.0f} / {d.max()}",
                    f"{100 * np.mean(d == 0):.0f}%",
                    f"{psnr:.1f}",
                ]
            )
    header = ["frames", "target", "full decode + resize [ms/frame]", "scaled [ms/frame]"]
    header += ["abs diff mean / p99 / max [grey levels]", "values equal", "PSNR [dB]"]
    body = "One thread (`time.thread_time`), `images.decode_compressed`:\n\n" + markdown_table(header, rows)
    print(body)
    write_section("jpeg_scaled", body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
