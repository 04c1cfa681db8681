"""irdp-eval: run a trained policy closed loop in a MuJoCo task and score it by the task's rules.

    irdp-eval --checkpoint runs/flip/last --task box_flip --trials 20 --out eval/flip
    irdp-eval --checkpoint runs/flip/last --task box_flip --data flip.zarr --out eval/flip --rerun
    irdp-eval --checkpoint runs/flip_dp/last --task box_flip --mode receding --out eval/flip_dp
    irdp-eval --server tcp://127.0.0.1:5555 --task box_flip --no-plots --out eval/flip_served
    irdp-eval --checkpoint runs/flip/last --task box_flip --variant hard --disturb --latency-ms 100,10 --out eval/h

With --server the trials run through a running `irdp-serve` (the robot's path: observation rows
sent by `irdp_model.client.PolicyClient`, the runner on the server) instead of an in-process
runner; with the same checkpoint, seeds and inference settings the results are the same, trial
for trial (tested). The server's --exec-horizon, --latency and --mode must match this command's. A
server that does not answer within --server-timeout-s (default 5 s) stops the run with a
one-line error naming the trial; the trials finished before it are in OUT/trials.jsonl.
The attention figure (plots of an in-process run of a transformer) comes from a second run of
the first seed with the attention recorded, which takes the runner off its incremental path
(equal to it only to float rounding): the scored trials are the same with or without --no-plots,
in-process or served (tested).

Trials use held-out seeds --seed-base + i (default 1000000 + i; `irdp-sim record` uses 0, 1, ...),
so the scene, the sensor noise and the policy's noise differ from every demonstration. SSL
models run with consistent inference (paper Alg. 1), the others (DP, variants without SSL) with
receding-horizon execution; both refresh the slow loop every --exec-horizon steps (paper: 6).

--latency-ms SLOW[,FAST] spends the policy's compute time in simulated time, as on a robot that
generates chunks asynchronously: a new chunk is usable SLOW ms after the observation it was
planned from while the current chunk's later rows keep being executed, each fast step's target
FAST ms after its observation, and a target ready inside a 0.1 s period takes over from that
instant (docs/evaluation.md; `measured`: this machine's own medians, timed on a short rollout first). --variant hard and --disturb select the
sim's hard task variant and its per-seed external push (docs/sim.md).

The policy sees what the ingest would have stored: the frame rendered at the recording's camera
size, JPEG-compressed as the recorder does, decoded and resized to the dataset's image size as
the ingest does (`irdp_data.images.decode_compressed`, scaled or not as the dataset's
`jpeg_scaled_decode` says); the wrench at the 10 Hz instants as the ingest samples it (optionally its
causal mean). --data reads these settings (and the recorded seeds, which must not overlap the
evaluation's, and the adaptive-stiffness parameters the --rerun recording's k_adp and virtual
target are computed with) from the training dataset; without it the recorder's and the ingest's
defaults apply, except the JPEG decoding, which follows the ingest configuration the checkpoint
stores (irdp-train keeps its dataset's).

OUT gets trials.jsonl (a line per trial, written as it finishes), results.json (per trial: seed,
success, reason, steps, forces, latency, first command step, disturbance), results.md (the
table), wrench/trial_NNN.png (force curves with the task's limit), strip.png (camera frames of
selected rollouts), attention.png (first-layer attention to visual vs force tokens over the first
rollout, transformer models) and, with --rerun, rollout.rrd (the first rollout, dataset layout).
"""

from __future__ import annotations

import sys

from pipelines.evaluation.cli import INFERENCE_FLAGS, build_parser
from pipelines.evaluation.cli import main as _main
from pipelines.evaluation.config import DEFAULT_SEED_BASE, EvalConfig
from pipelines.evaluation.latency import Latency, parse_latency
from pipelines.evaluation.observation import ObservationAdapter
from pipelines.evaluation.plots import figure, image_strip, plot_attention, plot_wrench, smooth
from pipelines.evaluation.report import results_markdown
from pipelines.evaluation.rerun_out import dataset_rows, write_rerun
from pipelines.evaluation.run import evaluate, policy_facts
from pipelines.evaluation.served import ServedRunner
from pipelines.evaluation.settings import checkpoint_scaled_decode
from pipelines.evaluation.trial import Trial, run_trial

__all__ = [
    "DEFAULT_SEED_BASE",
    "INFERENCE_FLAGS",
    "EvalConfig",
    "Latency",
    "ObservationAdapter",
    "ServedRunner",
    "Trial",
    "build_parser",
    "checkpoint_scaled_decode",
    "dataset_rows",
    "evaluate",
    "figure",
    "image_strip",
    "main",
    "parse_latency",
    "plot_attention",
    "plot_wrench",
    "policy_facts",
    "results_markdown",
    "run_trial",
    "smooth",
    "write_rerun",
]


def main(argv: list[str] | None = None) -> int:
    """irdp-eval (this module's docstring is its --help)."""
    return _main(argv, __doc__ or "")


if __name__ == "__main__":
    sys.exit(main())
