"""`make demo`: the main job on the embedded default, end to end, on a CPU.

    sim recordings (MCAP) -> irdp-data inspect -> irdp-data ingest -> irdp-data info
    -> irdp-data viz --save / --png -> irdp-train (a short run)
    -> irdp-eval (the checkpoint closed loop in the sim for a few seconds, consistent inference)

Every stage is the same command a user types; this module only chains them and says where the
outputs are. Re-running skips the recordings already made and the episodes already ingested, and
resumes the training run (which says it is finished when it is).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

from irdp_data.cli_runner import guarded
from irdp_data.errors import StageError

__all__ = ["main"]


def _stage(title: str, fn: Callable[[list[str]], int | None], argv: list[str]) -> None:
    print(f"\n=== {title}\n$ {' '.join(argv)}", flush=True)
    t0 = time.perf_counter()
    rc = fn(argv[1:])
    if rc:
        raise StageError(f"demo: stage '{title}' failed with exit code {rc}")
    print(f"--- {title}: {time.perf_counter() - t0:.1f} s", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder (default: demo_out)")
    parser.add_argument("--task", default="box_flip", help="sim task (default: box_flip)")
    parser.add_argument("--episodes", type=int, default=4, help="demonstrations to record (default: 4)")
    parser.add_argument("--train-steps", type=int, default=30, help="training steps of the short run (default: 30)")
    args = parser.parse_args(argv)
    return guarded(lambda: _run(args))


def _record_and_ingest(args: argparse.Namespace, irdp_sim: Callable, irdp_data: Callable) -> Path:
    """Recordings (only those missing), inspect, ingest, info, the viewer file and plots; the dataset."""
    out: Path = args.out
    demos = out / "demos" / args.task
    dataset = out / f"{args.task}.zarr"
    recordings = [str(p) for p in sorted(demos.glob("*.mcap"))] if demos.exists() else []
    if len(recordings) < args.episodes:
        _stage(
            "record demonstrations in MuJoCo",
            irdp_sim,
            ["irdp-sim", "record", "--task", args.task, "--episodes", str(args.episodes), "--out", str(demos)],
        )
        recordings = [str(p) for p in sorted(demos.glob("*.mcap"))]
    _stage("inspect the first recording", irdp_data, ["irdp-data", "inspect", recordings[0]])
    _stage(
        "ingest into a Zarr dataset",
        irdp_data,
        ["irdp-data", "ingest", *recordings, "--out", str(dataset), "--image-size", "96x96"],
    )
    _stage("dataset summary", irdp_data, ["irdp-data", "info", str(dataset)])
    viz = ["irdp-data", "viz", str(dataset), "--episode", "0", "--save", str(out / "episode0.rrd")]
    _stage("viewer file (Rerun) and PNG plots of episode 0", irdp_data, [*viz, "--png", str(out / "episode0.png")])
    return dataset


def _train_and_evaluate(args: argparse.Namespace, dataset: Path, irdp_train: Callable, irdp_eval: Callable) -> Path:
    """A short training run (resumed when it exists) and a short closed-loop evaluation; the run folder."""
    run_dir = args.out / "runs" / args.task
    train = ["irdp-train", "--data", str(dataset), "--out", str(run_dir), "--max-steps", str(args.train_steps)]
    resume = ["--resume"] if (run_dir / "last").exists() else []  # a re-run continues (or finds it finished)
    _stage("short training run", irdp_train, [*train, *resume])
    # A 30-step policy does not solve the task; this stage shows the loop runs, not a success rate.
    rollouts = ["irdp-eval", "--checkpoint", str(run_dir / "last"), "--task", args.task, "--data", str(dataset)]
    rollouts += ["--trials", "2", "--max-seconds", "3", "--out", str(args.out / "eval")]
    _stage("closed-loop rollouts of the checkpoint (short)", irdp_eval, rollouts)
    return run_dir


def _run(args: argparse.Namespace) -> int:
    from irdp_model.train import main as irdp_train
    from pipelines.data_cli import main as irdp_data
    from pipelines.evaluate import main as irdp_eval
    from pipelines.sim.cli import main as irdp_sim

    out: Path = args.out
    dataset = _record_and_ingest(args, irdp_sim, irdp_data)
    run_dir = _train_and_evaluate(args, dataset, irdp_train, irdp_eval)
    print(
        f"\ndemo done. Outputs in {out}/:\n"
        f"  recordings   {out / 'demos' / args.task}/\n  dataset      {dataset}\n  viewer file  {out / 'episode0.rrd'}  "
        f"(open with: rerun {out / 'episode0.rrd'})\n  plots        {out / 'episode0.png'}\n"
        f"  checkpoint   {run_dir}/last/\n  rollouts     {out / 'eval'}/  (results.md, trials.jsonl, wrench/, strip.png)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
