"""Gather the experiment's numbers from its work folder into results.json (run.sh's last stage).

python results/sensor/report.py WORK --out results/sensor/results.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from pipelines.revision import git_revision
from pipelines.stats import fisher_p

SETS = ("clean", "compensated", "uncompensated")


def _eval(work: Path, name: str) -> dict[str, Any] | None:
    path = work / "eval" / name / "results.json"
    if not path.is_file():
        return None
    res = json.loads(path.read_text())
    keys = ("n_success", "n_trials", "n_failure_force", "n_timeout", "checkpoint_step")
    return {k: res[k] for k in keys} | {"seeds": f"{res['seeds'][0]}-{res['seeds'][-1]}"}


def _check(work: Path, name: str) -> Any:
    path = work / f"check_{name}.json"
    return json.loads(path.read_text()) if path.is_file() and path.read_text().strip() else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("work")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    work = Path(args.work)
    wrench = json.loads((work / "wrench_vs_clean.json").read_text())
    evals = {name: _eval(work, name) for name in SETS}
    clean = evals["clean"]
    for name, res in evals.items():
        if res and clean and name != "clean":
            res["fisher_p_vs_clean"] = fisher_p(
                res["n_success"], res["n_trials"], clean["n_success"], clean["n_trials"]
            )
    out = {
        "revision": git_revision(),
        "calibration": (work / "logs" / "calibrate.log").read_text().strip(),
        "wrench_tcp_error_vs_clean": {Path(k).stem: v for k, v in wrench.items()},
        "check": {name: _check(work, name) for name in SETS},
        "evaluation_validation_seeds": evals,
    }
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out["evaluation_validation_seeds"], indent=1))


if __name__ == "__main__":
    main()
