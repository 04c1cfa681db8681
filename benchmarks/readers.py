"""Reader cost per message and memory flatness (not a test; prints a table, kept in RESULTS.md).

Writes recordings like the simulator's (30 Hz 640x480 JPEG, 1 kHz wrench, 500 Hz pose) with
RecordingWriter, then reads every message:
  (a) the floor: mcap's own reader yielding raw bytes, no decoding (baseline of this run);
  (b) mcap + mcap_ros2's decoder (the other candidate path);
  (c) `open_recording(...).messages()` (rosbags underneath), the path the toolkit uses;
and reports us/message per type and the ratios to (a) measured in the same run. Then the peak
RSS of reading a short and a 4x longer recording in fresh processes: it must stay flat.

  python benchmarks/readers.py [--seconds 30]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from _results import markdown_table, write_section  # noqa: E402

from irdp_data.images import encode_image  # noqa: E402
from irdp_data.readers import open_recording  # noqa: E402
from irdp_data.writers import RecordingWriter  # noqa: E402

T0 = 1_700_000_000 * 10**9


def make_recording(path: Path, seconds: int) -> None:
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    frames = [encode_image(np.roll(base, 5 * k, axis=1), quality=80) for k in range(30)]  # camera-sized JPEGs
    with RecordingWriter(path, overwrite=True) as w:
        for ms in range(seconds * 1000):
            t = T0 + ms * 1_000_000
            w.write_wrench("/ft", t, t + 200_000, [0.1, 0.2, -3.0, 0.0, 0.01, 0.0])
            if ms % 2 == 0:
                w.write_pose("/pose", t, t + 300_000, [0.4, 0.0, 0.3], [0.0, 0.0, 0.0, 1.0])
            if ms % 33 == 0:
                w.write_compressed_image("/cam", t, t + 5_000_000, frames[(ms // 33) % 30])


def _time(fn, topics: list[str]) -> tuple[float, int]:
    t = time.perf_counter()
    n = sum(1 for _ in fn(topics))
    return time.perf_counter() - t, n


def bench_paths(path: Path) -> list[list[str]]:
    """One table row per topic set: messages, us/message of each path, ratios to the floor."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    def floor(topics: list[str]):
        with open(path, "rb") as f:
            yield from make_reader(f).iter_messages(topics=topics, log_time_order=True)

    def mcap_ros2(topics: list[str]):
        with open(path, "rb") as f:
            yield from make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=topics, log_time_order=True
            )

    def toolkit(topics: list[str]):
        with open_recording(path) as rec:
            yield from rec.messages(topics)

    rows = []
    for topics in (["/ft"], ["/pose"], ["/cam"], ["/ft", "/pose", "/cam"]):
        t_floor, n = _time(floor, topics)
        t_m2, _ = _time(mcap_ros2, topics)
        t_tk, n_tk = _time(toolkit, topics)
        assert n_tk == n, (n_tk, n)
        us = lambda t, n=n: t / n * 1e6  # noqa: E731
        rows.append(
            [
                "+".join(topics),
                str(n),
                f"{us(t_floor):.1f}",
                f"{us(t_m2):.1f} ({t_m2 / t_floor:.2f}x)",
                f"{us(t_tk):.1f} ({t_tk / t_floor:.2f}x)",
            ]
        )
    return rows


def _peak_rss_mb(path: Path) -> float:
    code = (
        "import resource,sys; from irdp_data.readers import open_recording\n"
        "r=open_recording(sys.argv[1]); n=sum(1 for _ in r.messages(['/ft','/pose','/cam']))\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss/1024)"
    )
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True, cwd=REPO)
    return float(out.stdout.strip())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=int, default=30, help="length of the short recording (the long one is 4x)")
    args = parser.parse_args()
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(dir=os.environ.get("TMPDIR")) as tmp:
        short, long = Path(tmp) / "short.mcap", Path(tmp) / "long.mcap"
        t = time.perf_counter()
        make_recording(short, args.seconds)
        t_write = time.perf_counter() - t
        rows = bench_paths(short)
        size_mb = short.stat().st_size / 1e6
        make_recording(long, 4 * args.seconds)
        rss_short, rss_long = _peak_rss_mb(short), _peak_rss_mb(long)
    header = [
        "topics",
        "messages",
        "floor: raw bytes [us/msg]",
        "mcap_ros2 [us/msg] (x floor)",
        "toolkit [us/msg] (x floor)",
    ]
    body = (
        f"Reading every message of a {args.seconds} s recording ({size_mb:.0f} MB; 30 Hz 640x480 JPEG, 1 kHz "
        "wrench, 500 Hz pose), ratios to mcap's raw-bytes reader in the same run:\n\n"
        f"{markdown_table(header, rows)}\n\n"
        f"Peak RSS reading every message: {args.seconds} s {rss_short:.0f} MB, {4 * args.seconds} s "
        f"{rss_long:.0f} MB, ratio {rss_long / rss_short:.2f} (flat: about 1). RecordingWriter wrote the "
        f"{args.seconds} s recording at {args.seconds / t_write:.0f}x real time (JPEGs pre-encoded)."
    )
    print(body)
    write_section("readers", body, load_before=load_before)
    return 0


if __name__ == "__main__":
    sys.exit(main())
